"""The service template's pieces with a fake clock: the pacer's schedule, overruns and resync; the rate limit;
the control queue; the frozen heap."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import pytest

from ilosa.errors import ConfigError, IlosaError
from services.runtime import ControlQueue, Pacer, RateLimit, paced, resolve_argv

ROOT = Path(__file__).resolve().parents[2]


class FakeClock:
    """Monotonic time that moves only when told; ``wait`` advances it (as a sleeping thread would)."""

    def __init__(self) -> None:
        self.now = 100.0
        self.waits: list[float] = []

    def __call__(self) -> float:
        return self.now


class FakeStop:
    def __init__(self, clock: FakeClock, after: int) -> None:
        self.clock, self.left = clock, after

    def is_set(self) -> bool:
        return self.left <= 0

    def wait(self, seconds: float) -> bool:
        self.clock.waits.append(seconds)
        self.clock.now += seconds
        return False


def test_ticks_on_the_grid_when_the_body_is_quick():
    clock = FakeClock()
    stop = FakeStop(clock, 5)
    pacer = Pacer(0.01, clock=clock)
    starts = []
    for k in paced(pacer, stop):
        starts.append(clock.now)
        clock.now += 0.002  # the body takes 2 ms
        stop.left -= 1
    assert len(starts) == 5
    assert starts == pytest.approx([100.0 + 0.01 * k for k in range(5)])
    assert clock.waits == pytest.approx([0.008] * 5) and pacer.overruns == 0


def test_a_late_tick_catches_up_within_the_resync_bound_then_restarts_beyond_it():
    clock = FakeClock()
    pacer = Pacer(0.01, resync_after_s=0.05, clock=clock)
    clock.now += 0.03  # the first tick took 30 ms: three deadlines missed, within the 50 ms bound
    assert pacer.advance() == 0.0 and pacer.overruns == 1 and pacer.resyncs == 0
    assert pacer.next_at == pytest.approx(100.01)  # catching up: the next deadlines are already due
    clock.now += 0.2  # far behind: the schedule restarts from now
    assert pacer.advance() == 0.0 and pacer.resyncs == 1 and pacer.next_at == pytest.approx(clock.now)
    assert pacer.advance() == pytest.approx(0.01)  # then on the new grid


def test_resync_at_once_by_default():
    clock = FakeClock()
    pacer = Pacer(0.01, clock=clock)
    clock.now += 0.015
    pacer.advance()
    assert pacer.resyncs == 1 and pacer.next_at == pytest.approx(clock.now)
    assert pacer.remaining() == pytest.approx(0.0)


def test_paced_stops_when_the_event_is_set():
    stop = threading.Event()
    ticks = []
    for k in paced(0.001, stop):
        ticks.append(k)
        if k == 3:
            stop.set()
        assert k < 10  # bounded
    assert ticks == [0, 1, 2, 3]


@pytest.mark.parametrize("period, resync", [(0.0, 0.0), (-1.0, 0.0), (0.01, -1.0)])
def test_bad_pacer_settings_are_refused(period, resync):
    with pytest.raises(ConfigError):
        Pacer(period, resync)


def test_control_queue_answers_on_the_draining_thread():
    woken = threading.Event()
    controls = ControlQueue(notify=woken.set, timeout_s=10.0)
    threads: dict[str, int] = {}
    replies: dict[str, object] = {}

    def do(verb, request):
        threads[verb] = threading.get_ident()
        if verb == "bad":
            raise IlosaError("refused: bad request")
        return {"echo": request["x"]}

    def ask(verb):
        try:
            replies[verb] = controls.handler(verb)({"x": verb})
        except IlosaError as exc:
            replies[verb] = exc

    askers = [threading.Thread(target=ask, args=(v,)) for v in ("good", "bad")]
    for t in askers:
        t.start()
    answered = 0
    for _ in range(1000):  # bounded: both requests are queued within a moment
        answered += controls.drain(do)
        if answered == 2:
            break
        woken.wait(0.01)
    for t in askers:
        t.join(timeout=10)
    assert answered == 2 and woken.is_set()
    assert replies["good"] == {"echo": "good"}
    assert isinstance(replies["bad"], IlosaError) and "refused" in str(replies["bad"])
    assert set(threads.values()) == {threading.get_ident()}


def test_argv_none_means_sys_argv(monkeypatch):
    monkeypatch.setattr("sys.argv", ["prog", "--backend", "ros2"])
    assert resolve_argv(None) == ["--backend", "ros2"]
    assert resolve_argv([]) == []


def test_the_rate_limit_passes_a_jittery_stream_at_its_rate_whole_and_thins_a_faster_one():
    clock = FakeClock()
    limit = RateLimit(1000.0, burst=2.0, clock=clock)
    passed = 0
    for k in range(1000):  # 1 kHz arrivals, alternately 0.4 ms early and 0.4 ms late
        clock.now = 100.0 + 0.001 * k + (0.0004 if k % 2 else -0.0004)
        passed += limit.take()
    assert passed == 1000
    clock.now += 1.0
    passed = 0
    for k in range(3000):  # 3 kHz arrivals for 1 s: at most burst + rate * T pass
        clock.now += 1 / 3000
        passed += limit.take()
    assert 999 <= passed <= 1002
    assert not limit.take() and 0 < limit.wait_s() <= 0.001
    clock.now += limit.wait_s()
    assert limit.take()


@pytest.mark.parametrize("rate, burst", [(0.0, 2.0), (-1.0, 2.0), (10.0, 0.5)])
def test_a_rate_limit_refuses_a_bad_rate_or_burst(rate, burst):
    with pytest.raises(ConfigError, match="must be"):
        RateLimit(rate, burst)


def test_settle_heap_leaves_a_full_collection_only_what_the_service_makes_afterwards():
    # in a fresh interpreter with a service's imports: the collector's generations hold tens of thousands of
    # objects before, and only the ones made after settle_heap once it ran (the rest are frozen, still counted)
    code = ("import gc, services.policy.server\n"
            "from services.runtime import settle_heap\n"
            "before = len(gc.get_objects())\n"
            "settle_heap()\n"
            "after = len(gc.get_objects())\n"
            "junk = [[i] for i in range(100)]\n"
            "print(before, after, len(gc.get_objects()) - after, gc.get_freeze_count())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    before, after, made, frozen = map(int, out.stdout.split())
    assert before > 20_000 and frozen >= 0.9 * before
    assert after < 100 and made >= 100  # what it makes afterwards is tracked (and collected) as before


def test_control_queue_hands_a_later_verb_its_reply_and_queues_without_waiting():
    """``later`` verbs are answered by whoever got the Reply (here another thread); ``put`` does not wait."""
    controls = ControlQueue(timeout_s=10.0, name="plant control")
    done: list[str] = []
    answered_by: list[int] = []

    def later(request, reply):
        def job():
            answered_by.append(threading.get_ident())
            reply.answer(lambda: {"drawn": request["x"]})
        worker = threading.Thread(target=job)
        worker.start()
        worker.join(timeout=10)

    queued = controls.put("reset", {})
    late = controls.put("render", {"x": 7})
    assert controls.drain(lambda verb, _r: done.append(verb) or {"ok": verb}, later={"render": later}) == 2
    assert done == ["reset"] and queued.wait("reset", 1.0) == {"ok": "reset"}
    assert late.wait("render", 1.0) == {"drawn": 7} and answered_by[0] != threading.get_ident()
    with pytest.raises(IlosaError, match="plant control 'info' was not handled"):
        ControlQueue(timeout_s=0.01, name="plant control").handler("info")({})
