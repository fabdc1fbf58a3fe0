"""The contract of a chain_node member: what the composed chain calls on the nodes it holds.

In the spirit of ros2_control's controller interface: the chain (the manager) owns the thread and calls
each member's step, `pump()`, right after the member before it published; nothing else drives a member.
Each role is a `typing.Protocol` (runtime-checkable: test/test_chain_member.py checks the real nodes). The
run's mode is the member's `p["lockstep"]` (true: simulation time, one pass per period; false: realtime).
"""
from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:
    from eha_control.nodes.polled import Polled, PolledInputs
    from eha_control.rt.loop import DeadlineLoop

__all__ = ["CanSource", "ChainMember", "Controller", "Estimator", "Looped", "Pumped", "Recorder", "SimSource",
           "Ticked"]


@runtime_checkable
class ChainMember(Protocol):
    """Every member: its parameters and its end-of-run hook (runner.shut_down calls it)."""

    p: dict[str, Any]  # the node's declared parameters (`lockstep`, `summary_path`, ...)

    def on_shutdown(self) -> None:
        """Stop: write the end-of-run summary, close what the node holds."""
        ...


@runtime_checkable
class Pumped(ChainMember, Protocol):
    """A member whose polled inputs the chain takes and answers, one `pump()` per pass."""

    inputs: PolledInputs  # its polled subscriptions (the chain waits on all of them together)
    counts: dict[str, int]  # what it answered, published and rejected so far [-]

    def pump(self) -> bool:
        """Take what is queued now and answer it; True if anything was taken."""
        ...


@runtime_checkable
class SimSource(Pumped, Protocol):
    """plant_node, the state's source in simulation: `pump()` takes and applies the valve currents; in realtime
    its deadline loop steps the chain (`realtime_step` samples the state)."""

    def realtime_step(self, now: float) -> None:
        """One realtime period at monotonic time `now` [s]: advance the plant, publish the state."""
        ...


@runtime_checkable
class CanSource(Pumped, Protocol):
    """can_bridge_node, the state's source on the rig: `pump()` forwards the valve currents; the chain's thread
    takes over its CAN I/O records and publishes them one at a time."""

    def take_over_io(self) -> int | None:
        """The I/O child's pipe to wait on from now on (None: an in-process bus, read by its own thread)."""
        ...

    def drain_one(self) -> bool:
        """Publish the next record of the I/O child; False when none is left."""
        ...

    def take_over_bridge(self) -> Any:
        """The bridge for the chain's thread to drive (`chain_io`), None with an I/O child or thread."""
        ...


@runtime_checkable
class Estimator(Pumped, Protocol):
    """dob_node: `pump()` answers every queued state with d_hat; `counts["answered"]` (fault_inject counts it)."""

    sub_state: Polled  # its state subscription (the chain's in-process CAN driver waits on it)


@runtime_checkable
class Controller(Pumped, Protocol):
    """controller_node: lockstep `pump()`, realtime `step_on_state`; `counts["published"]` currents so far."""

    dt: float  # the control period [s]

    def step_on_state(self, now: float) -> bool:
        """Realtime: a control step if a new state is queued (or none came for state_timeout); True if stepped."""
        ...

    def publish_u(self, u: float) -> None:
        """Send the valve current u [mA] (a fault sends 0 mA through it at once)."""
        ...


@runtime_checkable
class Looped(Protocol):
    """Realtime plant and controller: the deadline loop that steps them (the chain sets the controller's to the
    plant's, whose loop then runs the chain)."""

    loop: DeadlineLoop  # calls its step every period at absolute deadlines


@runtime_checkable
class Recorder(ChainMember, Protocol):
    """recorder_node: the chain hands it what is queued every poll_period, and drains it after the run."""

    def take_due(self, now: float) -> int:
        """Write what is queued if poll_period has passed since the last take (monotonic `now` [s]); how many."""
        ...

    def drain(self, serve: Callable[[float], None]) -> None:
        """After a stop: take in what DDS still holds, `serve(timeout)` serving the executor meanwhile."""
        ...

    def schedule_writer(self, chain_priority: int) -> str:
        """Its bag writer thread's scheduling for a chain at SCHED_FIFO `chain_priority` (0: normal); why not, or ''."""
        ...


@runtime_checkable
class Ticked(ChainMember, Protocol):
    """reference_node composed in realtime: `tick()` between the chain's steps instead of a timer."""

    def tick(self) -> None:
        """Publish the next trajectory message if it is due."""
        ...
