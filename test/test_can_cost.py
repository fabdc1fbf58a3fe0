"""tools/can_cost: a bad argument is one line and exit 2; the emulator step's figure is measured on python-can's
in-process virtual bus (no network), with the frames the emulator sends per step counted."""
from __future__ import annotations

import math

from eha_control.tools import can_cost


def test_a_bad_frame_count_is_one_line_and_exit_2(capsys) -> None:
    for argv in (["--frames", "x"], ["--frames", "5"]):
        try:
            code = can_cost.main(argv)
        except SystemExit as exc:  # argparse's exit
            code = int(exc.code or 0)
        err = capsys.readouterr().err.strip()
        assert code == 2 and len(err.splitlines()) == 1 and "--frames" in err, err


def test_the_step_figure_counts_the_frames_sent_per_step() -> None:
    fig = can_cost.step_cost(200)
    # ENCODER and PRESSURES every step, DRIVER_STATUS and SUPPLY every 10th (10 ms at 1 ms)
    assert fig["frames_sent_per_step"] == 2.2
    assert all(math.isfinite(v) for v in fig.values())  # the CPU figures themselves are the machine's
