"""The live tests' retry rule (tests/retries.py): when a timing figure is judged, and when it is excused."""

from __future__ import annotations

from cpu_watch import Stall, Watched
from retries import (
    FLOOR_OVERLOADED,
    REFERENCE_AFLC_STEP_US,
    SLOW_MACHINE,
    Excuse,
    Floor,
    least_disturbed,
    machine_floor,
)


def always(disturbed: bool) -> tuple[bool, float, str]:
    return disturbed, 1.0 if disturbed else 0.0, "disturbed" if disturbed else "clean"


class NoWatch:
    """A stand-in for `CpuWatch` where the floor is given: it watches nothing."""

    watched = Watched((), frozenset(), None)

    def __enter__(self) -> NoWatch:
        return self

    def __exit__(self, *_exc: object) -> None:
        pass


def test_a_clean_attempt_is_judged_and_the_machine_is_not_probed() -> None:
    # one clean run shows the machine could hold the bounds: nothing to excuse, no probe needed
    probed: list[int] = []

    def probe() -> Floor:
        probed.append(1)
        return Floor(1.0, 1e6)

    excuse = Excuse()
    result = least_disturbed(
        lambda i: i, lambda i: always(False), excuse=excuse, floor=lambda _: probe(), watch=NoWatch
    )
    assert (result, excuse.reason, probed) == (1, None, [])


def test_a_disturbed_attempt_on_a_machine_at_its_floor_is_repeated_and_a_clean_one_judged() -> None:
    # the machine could hold the bounds after attempt 1: the disturbance was passing, so attempt 2 is judged
    excuse = Excuse()
    fine = Floor(0.0, REFERENCE_AFLC_STEP_US)
    result = least_disturbed(lambda i: i, lambda i: always(i < 2), excuse=excuse, floor=lambda _: fine, watch=NoWatch)
    assert (result, excuse.reason) == (2, None)


def test_the_first_floor_below_ends_the_attempts_and_excuses_them() -> None:
    # a machine found below its floor cannot judge timing: more runs on it would only cost the suite time
    excuse = Excuse()
    floors = iter([Floor(0.0, REFERENCE_AFLC_STEP_US), Floor(0.05, REFERENCE_AFLC_STEP_US)])
    ran: list[int] = []

    def run(attempt: int) -> int:
        ran.append(attempt)
        return attempt

    least_disturbed(run, lambda i: always(True), excuse=excuse, floor=lambda _: next(floors), watch=NoWatch)
    assert ran == [1, 2] and excuse.reason is not None and "during attempt 2" in excuse.reason
    assert "5.00%" in excuse.reason and "every attempt was disturbed" in excuse.reason


def test_every_attempt_disturbed_on_a_machine_whose_cpus_kept_their_timers_is_not_excused() -> None:
    # the machine served 1 kHz at its usual speed during the runs: the project's own code missed the bounds
    excuse = Excuse()
    fine = Floor(FLOOR_OVERLOADED / 2, REFERENCE_AFLC_STEP_US)
    least_disturbed(lambda i: i, lambda i: always(True), excuse=excuse, floor=lambda _: fine, watch=NoWatch)
    assert excuse.reason is None


def test_every_attempt_disturbed_on_a_machine_whose_cpu_stalled_is_excused_with_both_figures() -> None:
    # a watch above every thread of the project missing its deadlines is the machine's, not the code's
    excuse = Excuse()
    late = Floor(0.05, REFERENCE_AFLC_STEP_US)
    least_disturbed(lambda i: i, lambda i: always(True), excuse=excuse, floor=lambda _: late, watch=NoWatch)
    assert excuse.reason is not None and "5.00%" in excuse.reason and "judged: disturbed" in excuse.reason


def test_every_attempt_disturbed_on_a_machine_that_computes_slowly_is_excused() -> None:
    # a CPU at a fraction of its speed holds a bare loop but not a node's tick work: the machine, not the code
    excuse = Excuse()
    slow = Floor(0.0, (SLOW_MACHINE + 1) * REFERENCE_AFLC_STEP_US)
    least_disturbed(lambda i: i, lambda i: always(True), excuse=excuse, floor=lambda _: slow, watch=NoWatch)
    assert excuse.reason is not None and f"{(SLOW_MACHINE + 1) * REFERENCE_AFLC_STEP_US:.1f} us" in excuse.reason


def test_the_machine_floor_is_a_fraction_of_deadlines_and_a_step_cost() -> None:
    # real watches on every CPU for a short while, then a real AFLC step
    now = machine_floor(seconds=0.2)
    assert 0.0 <= now.missed <= 1.0 and now.aflc_step_us > 0.0


def test_each_attempt_is_watched_and_its_floor_taken_from_its_own_watch() -> None:
    # the floor that judges an attempt is the machine during that attempt, not before or after it
    seen: list[Watched] = []
    second = 1_000_000_000
    late = (Stall(0, second, 100.0), Stall(0, second + 1, 400.0))
    watches = [Watched((), frozenset({0}), None), Watched(late, frozenset({0}), None)]

    class Recorded(NoWatch):
        def __enter__(self) -> Recorded:
            self.watched = watches.pop(0)
            return self

    def floor(watched: Watched) -> Floor:
        seen.append(watched)
        return Floor(watched.worst_missed(), REFERENCE_AFLC_STEP_US)

    excuse = Excuse()
    least_disturbed(lambda i: i, lambda i: always(True), excuse=excuse, floor=floor, watch=Recorded)
    assert [w.worst_missed() for w in seen] == [0.0, 0.5] and "50.00%" in str(excuse.reason)
