"""Recovery without an operator: after a peer is killed (-9) and the supervisor restarts it, a
lockstep or realtime run is back to normal within 1 s of the peer's return (issue 11)."""

from __future__ import annotations

import os
import signal
import time

import pytest

from ohsn_common import messages as m
from ohsn_common import topics as tp
from tests.integration.stack import Launched

STAGES = ("coop_inference", "horizon_policy", "mpc")


class Watch:
    """Commands (genuine: from the MPC), odometry (the simulator's steps) and liveliness events,
    with their arrival times."""

    def __init__(self, up: Launched) -> None:
        self.bus, self.inbox = up.bus()
        self.cmd_key, self.odom_key = tp.key(up.robot_id, tp.CMD_VEL), tp.key(up.robot_id, tp.ODOM)
        self.bus.subscribe([self.cmd_key, self.odom_key], self.inbox)
        self.events: list[tuple[float, str, bool]] = []
        self.bus.watch_alive(
            [*STAGES, "sim_source"], lambda s, a: self.events.append((time.monotonic(), s, a))
        )
        self.cmds: list[tuple[float, m.Message]] = []
        self.steps: list[float] = []

    def poll(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.inbox.wait(0.05)
            for r in self.inbox.pop_all():
                if r.key == self.cmd_key:
                    self.cmds.append((r.t_recv, m.decode(r.payload, m.VELOCITY_CMD)))
                else:
                    self.steps.append(r.t_recv)

    def until(self, timeout: float, pred) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.poll(0.1)
            if pred():
                return True
        return False

    def came_up(self, service: str, after: float) -> float | None:
        return next((t for t, s, a in self.events if s == service and a and t > after), None)


@pytest.fixture
def launched(tmp_path, request):
    up = Launched(tmp_path, request.param, "recov", "--forever", "--fixed-horizon", "4")
    yield up
    up.close()


def _nominal_after(w: Watch, t: float) -> float | None:
    return next((tr for tr, c in w.cmds if tr > t and c["mode"] == "nominal"), None)


@pytest.mark.parametrize("launched", ["lockstep", "realtime"], indirect=True)
def test_runs_resume_within_a_second_after_a_peer_restarts(launched):
    up = launched
    w = Watch(up)
    assert w.until(120, lambda: _nominal_after(w, 0.0) is not None), up.log()[-3000:]
    lockstep = "(lockstep clock)" in up.log().splitlines()[0]
    clock = "lockstep" if lockstep else "realtime"
    for peer in STAGES:
        w.poll(1.0)
        t_kill = time.monotonic()
        os.kill(up.pid(peer), signal.SIGKILL)
        assert w.until(60, lambda p=peer, tk=t_kill: w.came_up(p, tk) is not None), up.log()[-2000:]
        t_up = w.came_up(peer, t_kill)
        # Normal again within 1 s of the peer's return: nominal commands, and (lockstep) the
        # simulation stepping at its own pace again, with no operator action.
        assert w.until(5, lambda t=t_up: _nominal_after(w, t) is not None)
        back = _nominal_after(w, t_up) - t_up
        assert back <= 1.0, f"{peer}: nominal {back:.2f} s after it came back ({clock})"
        print(
            f"{clock}: {peer} killed, back after {t_up - t_kill:.2f} s, nominal {back:.3f} s later"
        )
        if os.environ.get("OHSN_DEBUG_RECOVERY"):
            print(
                [
                    (round(t - t_up, 3), c["mode"], c["tracks_seq"])
                    for t, c in w.cmds
                    if t_up - 0.1 < t < t_up + back + 0.05
                ][:40]
            )
        w.poll(1.0)
        steps = [t for t in w.steps if t_up + back < t <= t_up + back + 1.0]
        assert len(steps) >= (10 if lockstep else 3), (
            f"{peer}: {len(steps)} steps in the second after"
        )
        if peer != "mpc":  # without Stage I or II the robot kept going on conservative defaults
            during = [c for t, c in w.cmds if t_kill < t < t_up]
            assert during and all(c["mode"] != "stopped" for c in during[1:]), peer
    assert "restarted coop_inference" in up.log() and "restarted mpc" in up.log()


def test_a_killed_simulator_continues_its_episodes_and_keeps_the_results(tmp_path):
    import json

    up = Launched(tmp_path, "lockstep", "recsim", "--episodes", "3", "--fixed-horizon", "4")
    probe, inbox = up.bus()
    try:
        probe.subscribe([tp.key(up.robot_id, tp.EPISODE)], inbox)
        ends: list[int] = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not ends:
            inbox.wait(0.2)
            for r in inbox.pop_all():
                ev = m.decode(r.payload, m.EPISODE)
                if ev["event"] == "end":
                    ends.append(ev["index"])
        assert ends == [0], up.log()[-2000:]
        results = up.run_dir() / "results.json"
        while time.monotonic() < deadline and not results.exists():  # written after the event
            time.sleep(0.01)
        first = json.loads(results.read_text())["episodes"]
        os.kill(up.pid("sim_source"), signal.SIGKILL)
        assert up.proc.wait(180) == 0, up.log()[-3000:]
    finally:
        probe.close()
        up.close()
    assert "restarted sim_source" in up.log()
    episodes = json.loads(results.read_text())["episodes"]
    assert [e["index"] for e in episodes] == [0, 1, 2]
    assert episodes[0] == first[0]  # the episode finished before the crash is kept as it was
