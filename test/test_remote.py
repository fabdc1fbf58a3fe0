"""The shell tools' service call (`tools/remote.call`): a request whose answer is lost is sent again."""
from __future__ import annotations

import time

import pytest
import rclpy
from rclpy.task import Future

from eha_control.tools import remote


class LosingClient:
    """A client whose first `lost` requests are never answered (their responses dropped, as rmw_fastrtps drops a
    response to a client it has not matched yet); later ones are answered at once. Counts requests and removals."""

    srv_name = "/plant_node/set_parameters"

    def __init__(self, lost: int) -> None:
        self.lost, self.sent, self.removed = lost, 0, 0

    def wait_for_service(self, timeout_sec: float) -> bool:
        return True

    def call_async(self, request: object) -> Future:
        self.sent += 1
        fut = Future()
        if self.sent > self.lost:
            fut.set_result(("answer", request))
        return fut

    def remove_pending_request(self, fut: Future) -> None:
        self.removed += 1


@pytest.fixture
def node():
    rclpy.init()
    n = rclpy.create_node("test_remote", start_parameter_services=False)
    yield n
    n.destroy_node()
    rclpy.try_shutdown()


def test_a_lost_answer_is_asked_again(node, monkeypatch) -> None:
    monkeypatch.setattr(remote, "WAIT", [1.0])  # as a CLI test in this process may leave it: `wait` is the call's
    cli = LosingClient(lost=2)
    t0 = time.monotonic()
    assert remote.call(node, cli, "req", wait=10.0) == ("answer", "req")
    assert cli.sent == 3 and cli.removed == 2  # the two unanswered requests are withdrawn
    assert time.monotonic() - t0 >= 2 * remote.RESEND_S  # each waited its RESEND_S before the next


def test_no_answer_at_all_is_one_line_after_the_wait(node, monkeypatch) -> None:
    monkeypatch.setattr(remote, "WAIT", [2.5])
    cli = LosingClient(lost=1000)
    with pytest.raises(remote.ToolError, match=r"did not answer in 2 s \(\d+ requests\)"):
        remote.call(node, cli, "req")
    assert cli.sent >= 3 and cli.removed == cli.sent  # one per RESEND_S over the wait, each withdrawn
