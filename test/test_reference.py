"""Reference profiles: each derivative is the time derivative of the one before (central differences)."""
import pytest

from eha_control.config import load_params
from eha_control.reference import Reference, shift

H = 1e-6  # [s] central-difference step; truncation error ~H^2 * (next derivative)


@pytest.mark.parametrize("profile", ["sine", "step", "chirp", "multisine"])
def test_derivatives_consistent(profile):
    ref = Reference.from_dict({**load_params()["reference_node"], "profile": profile})
    for t in (0.13, 0.55, 0.61, 1.7, 3.3):
        lo, hi, mid = ref(t - H), ref(t + H), ref(t)
        for i in range(3):
            fd = (hi[i] - lo[i]) / (2 * H)
            scale = max(abs(mid[i + 1]), 1e-3 * ref.amplitude)
            assert fd == pytest.approx(mid[i + 1], abs=1e-5 * scale + 1e-9), (profile, t, i)


def test_paper_sine_and_shift():
    ref = Reference.from_dict(load_params()["reference_node"])
    assert ref(0.25)[0] == pytest.approx(0.008)
    r = ref(0.1)
    assert shift(r, 0.0) is r
    assert shift(r, 1e-3)[0] == pytest.approx(ref(0.101)[0], abs=1e-12)


def test_unknown_profile_rejected():
    with pytest.raises(ValueError):
        Reference(profile="square", amplitude=0.01)
