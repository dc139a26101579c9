"""Gas readings placed on the vehicle's reported track (gcs/link/reading_placement.py),
against a track known in closed form: constant acceleration, reports 0.1 s apart."""

import pytest

from gcs.link.reading_placement import ReadingPlacer

A = (1.5, -2.0, 0.5)  # m/s^2
V0 = (2.0, 1.0, -0.5)  # m/s


def track(t: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Position and velocity at t of p = v0 t + a t^2 / 2."""
    pos = tuple(v * t + 0.5 * a * t * t for v, a in zip(V0, A, strict=True))
    vel = tuple(v + a * t for v, a in zip(V0, A, strict=True))
    return pos, vel


def report(placer: ReadingPlacer, t: float):
    return placer.position(t, *track(t))


def test_a_reading_between_two_reports_lies_on_the_track():
    placer = ReadingPlacer()
    for k in range(4):  # one report lost: 0.0, 0.1, 0.3 (0.2 never came)
        if k != 2:
            report(placer, 0.1 * k)
    (placed,) = placer.reading(0.23, 7.0)
    assert placed.t == 0.23 and placed.value == 7.0
    assert placed.local_ned == pytest.approx(track(0.23)[0], abs=1e-12)  # Hermite is exact here
    # what moving the last report before it on by its velocity gives: 3 cm off
    (p, v) = track(0.1)
    moved_on = tuple(x + u * 0.13 for x, u in zip(p, v, strict=True))
    assert max(abs(a - b) for a, b in zip(moved_on, track(0.23)[0], strict=True)) > 0.01


def test_a_reading_newer_than_every_report_waits_for_the_next():
    placer = ReadingPlacer()
    report(placer, 0.0)
    report(placer, 0.1)
    assert placer.reading(0.15, 1.0) == []  # nothing after 0.1 yet
    (placed,) = report(placer, 0.2)
    assert placed.t == 0.15 and placed.local_ned == pytest.approx(track(0.15)[0], abs=1e-12)


def test_a_report_arriving_late_still_fills_its_gap():
    placer = ReadingPlacer()
    report(placer, 0.0)
    report(placer, 0.3)
    report(placer, 0.1)  # overtaken on the way
    (placed,) = placer.reading(0.05, 1.0)
    assert placed.local_ned == pytest.approx(track(0.05)[0], abs=1e-12)


def test_a_reading_that_waited_too_long_is_moved_on_from_the_last_report():
    placer = ReadingPlacer(wait_s=0.5)
    report(placer, 0.0)
    assert placer.reading(0.2, 1.0) == []
    assert placer.reading(0.6, 2.0) == []  # the first has waited 0.4 s
    (late,) = placer.reading(0.71, 3.0)  # now 0.51 s: given up on, moved on by v(0) t
    assert late.t == 0.2
    assert late.local_ned == pytest.approx(tuple(v * 0.2 for v in V0), abs=1e-12)


def test_a_restarted_vehicle_starts_a_new_track_and_no_reading_comes_before_a_report():
    placer = ReadingPlacer(reboot_gap_s=10.0)
    assert placer.reading(1.0, 1.0) == []  # no report yet: nowhere to put it
    report(placer, 50.0)
    assert placer.reading(60.0, 1.0) == []  # waits for a report after 50 s
    placer.position(0.2, (9.0, 9.0, 9.0), (0.0, 0.0, 0.0))  # rebooted: its clock went back
    (placed,) = placer.reading(0.1, 2.0)
    assert placed.local_ned == (9.0, 9.0, 9.0)  # the new track only; the old reading dropped
