"""`ohsn bench-mpc`: MPC solve time per horizon on states from real episodes, and the same
MPC as a nonlinear program in CasADi + IPOPT on the same states (speed ratio, cost gap).

States: episodes of the three open-plane crowds (or of `--scenario`, e.g. the room with
pillars) driven by the MPC (h = 6, no cooperation); at each step the controller is handed
*all 20 humans* (true positions and velocities, no occlusion), the worst case of the target
"20 pedestrians". The reach filter of `MpcController.select` stays on as in operation;
`--no-filter` puts every human into the QP as a stress test. Among walls every solve gets
what the planner gives it in operation (`Planner.local_goal`, `near_walls`): the point
along the route as its goal and the walls it could reach as hard rows; IPOPT gets the same
walls as exact distance DTCBFs (every segment, every stage, no slack).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ohsn_common.mpc.config import MpcConfig
from ohsn_common.mpc.controller import MpcController, rollout
from ohsn_common.mpc.planner import Planner
from ohsn_common.mpc.policy import FixedHorizon, MpcPolicy, NoCoop
from ohsn_common.predict.base import Prediction, constant_velocity
from ohsn_common.progress import tracked
from ohsn_common.sim.config import Scenario
from ohsn_common.sim.scenarios import BUILTIN, make_episode
from ohsn_common.sim.world import World
from ohsn_common.state import Observation, RobotState


@dataclass(frozen=True)
class State:
    robot: RobotState
    goal: np.ndarray
    pos: np.ndarray  # (20, 2) every human
    vel: np.ndarray
    episode: int
    walls: np.ndarray  # (j, 4) the walls the robot's map shows at this step (none: open plane)


def sample_states(n_states: int, seed: int, scenarios: list[Scenario] | None = None) -> list[State]:
    scenarios = scenarios or [BUILTIN[name] for name in ("low", "mid", "high")]
    states: list[State] = []
    per = math.ceil(n_states / len(scenarios))
    for i, sc in enumerate(scenarios):
        policy = MpcPolicy(sc, FixedHorizon(6), NoCoop())
        ep = 1000 * i  # episodes of different scenarios never share an index
        got = 0
        while got < per:
            world = World(make_episode(sc, seed, ep))
            policy.reset()
            while not world.done and got < per:
                c = world.crowd
                obs = world.observe()
                states.append(State(world.robot, world.goal.copy(), c.pos.copy(), c.vel.copy(),
                                    ep, obs.walls.copy()))  # fmt: skip
                got += 1
                world.step(policy.act(world.robot, world.goal, obs))
            ep += 1
    return states[:n_states]


class WallsAsPlanned:
    """What the planner hands the MPC among walls: the goal along the route, the walls near.
    One per run of states; a new episode forgets the walls seen (as the planner's reset)."""

    def __init__(self, sc: Scenario, cfg: MpcConfig) -> None:
        self.planner = Planner(sc.robot, sc.humans.radius, cfg)
        self.episode = -1

    def __call__(self, st: State, steps: int) -> tuple[np.ndarray, np.ndarray | None]:
        if st.episode != self.episode:
            self.planner.reset()
            self.episode = st.episode
        obs = Observation(0.0, np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)),
                          walls=st.walls)  # fmt: skip
        goal = self.planner.local_goal(st.robot, st.goal, obs)
        return goal, self.planner.near_walls(st.robot, steps)


class IpoptMpc:
    """The same problem without the QP approximations: nonlinear dynamics, exact CBF, exact cost."""

    def __init__(
        self, h: int, n_peds: int, cfg: MpcConfig, accel_max: float, n_walls: int = 0,
        r_wall: float = 0.0,
    ):  # fmt: skip
        import casadi as ca

        self.h, self.n, self.cfg, self.n_walls = h, n_peds, cfg, n_walls
        u = ca.SX.sym("u", 2, h)
        x = ca.SX.sym("x", 3, h)
        s = ca.SX.sym("s", h)
        n_par = 3 + 2 + 3 * h + 6 * n_peds
        par = ca.SX.sym("p", n_par + 4 * n_walls)
        segs = ca.reshape(par[n_par:], n_walls, 4) if n_walls else None
        x0, u_prev = par[0:3], par[3:5]
        target = ca.reshape(par[5 : 5 + 2 * h], 2, h)  # where x_{k+1} should be (goal or plan)
        w_target = par[5 + 2 * h : 5 + 3 * h]
        peds = ca.reshape(par[5 + 3 * h : n_par], n_peds, 6)  # px py vx vy R pc (R = 0: unused)
        dt = cfg.dt
        cost = ca.SX(0)
        g = []
        lbg: list[float] = []
        ubg: list[float] = []
        xs = [x0] + [x[:, k] for k in range(h)]
        for k in range(h):
            v, w = u[0, k], u[1, k]
            th = xs[k][2] + 0.5 * w * dt
            nxt = ca.vertcat(
                xs[k][0] + v * dt * ca.cos(th), xs[k][1] + v * dt * ca.sin(th), xs[k][2] + w * dt
            )
            g.append(x[:, k] - nxt)
            lbg += [0, 0, 0]
            ubg += [0, 0, 0]
            vp = u_prev[0] if k == 0 else u[0, k - 1]
            wp = u_prev[1] if k == 0 else u[1, k - 1]
            cost += (
                cfg.r_v * v**2
                + cfg.r_omega * w**2
                + cfg.r_dv * (v - vp) ** 2
                + cfg.r_domega * (w - wp) ** 2
            )
            if k > 0:
                g.append(u[0, k] - u[0, k - 1])
                lbg.append(-cfg.dt * accel_max)
                ubg.append(cfg.dt * accel_max)
            p = x[0:2, k]
            cost += w_target[k] * ca.sumsqr(p - target[:, k])
            social, rows = _people_terms(ca, xs[k][0:2], p, peds, k, cfg)
            cost += social
            g += [row + s[k] for row in rows]
            lbg += [0] * len(rows)
            ubg += [ca.inf] * len(rows)
            if segs is not None:
                rows = _wall_dtcbf(ca, xs[k][0:2], p, segs, r_wall, cfg.wall_gamma)
                g += rows
                lbg += [0] * len(rows)
                ubg += [ca.inf] * len(rows)
            cost += cfg.slack_penalty * cfg.slack_decay**k * s[k] + cfg.slack_quad * s[k] ** 2
        z = ca.vertcat(ca.reshape(u, -1, 1), ca.reshape(x, -1, 1), s)
        self.nz = z.shape[0]
        self.f = ca.Function("f", [z, par], [cost])
        opts: dict[str, int | str | float] = {
            "ipopt.print_level": 0,
            "print_time": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": 1e-6,
        }
        self.solver = ca.nlpsol(
            "mpc", "ipopt", {"x": z, "f": cost, "g": ca.vertcat(*g), "p": par}, opts
        )
        self.lbg, self.ubg = lbg, ubg

    def params(self, robot: RobotState, target: np.ndarray, w_target: np.ndarray, pos, vel,
               radius, coop, walls: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
        """target (h, 2) and w_target (h,) exactly as the QP got them (MpcController.targets);
        walls (j <= n_walls, 4), the unused slots a far-away segment that binds nothing."""
        peds = np.zeros((self.n, 6))
        m = pos.shape[0]
        peds[:m, 0:2], peds[:m, 2:4], peds[:m, 4], peds[:m, 5] = pos, vel, radius, coop
        segs = np.tile([FAR_M, FAR_M, FAR_M + 1.0, FAR_M], (self.n_walls, 1))
        if walls is not None and len(walls):
            segs[: len(walls)] = walls[: self.n_walls]
        head = [robot.x, robot.y, robot.theta, robot.v, robot.omega]
        return np.concatenate([head, target.T.reshape(-1, order="F"), w_target,
                               peds.reshape(-1, order="F"), segs.reshape(-1, order="F")])  # fmt: skip

    def bounds(self, robot: RobotState, rc) -> tuple[np.ndarray, np.ndarray]:
        h = self.h
        lo = np.full(self.nz, -np.inf)
        hi = np.full(self.nz, np.inf)
        lo[0 : 2 * h : 2], hi[0 : 2 * h : 2] = rc.v_min, rc.v_max
        lo[1 : 2 * h : 2], hi[1 : 2 * h : 2] = -rc.omega_max, rc.omega_max
        dv = rc.accel_max * self.cfg.dt
        lo[0] = max(rc.v_min, min(rc.v_max, robot.v - dv))
        hi[0] = min(rc.v_max, max(rc.v_min, robot.v + dv))
        lo[5 * h :] = 0.0
        return lo, hi

    def pack(self, u: np.ndarray, x0: np.ndarray, p: np.ndarray) -> np.ndarray:
        """z for inputs u: states by roll-out, slacks the smallest that make every CBF row hold."""
        xs = rollout(x0, u, self.cfg.dt)
        g = np.asarray(self.g_rows(xs, p))
        return np.concatenate([u.reshape(-1), xs[1:].reshape(-1), np.maximum(0.0, -g.min(axis=1))])

    def g_rows(self, xs: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The people's CBF rows (the slacked ones) at states xs."""
        peds = p[5 + 3 * self.h : 5 + 3 * self.h + 6 * self.n].reshape(6, self.n).T
        rows = np.zeros((self.h, max(self.n, 1)))
        for k in range(self.h):
            for i in range(self.n):
                if peds[i, 4] <= 0:
                    continue
                q1 = peds[i, 0:2] + (k + 1) * self.cfg.dt * peds[i, 2:4]
                q0 = peds[i, 0:2] + k * self.cfg.dt * peds[i, 2:4]
                h1 = np.hypot(*(xs[k + 1, :2] - q1)) - peds[i, 4]
                h0 = np.hypot(*(xs[k, :2] - q0)) - peds[i, 4]
                rows[k, i] = h1 - (1 - self.cfg.gamma) * h0
        return rows


FAR_M = 1e4  # where IPOPT's unused wall slots lie


def _people_terms(ca, p0, p1, peds, k: int, cfg: MpcConfig) -> tuple:
    """Stage k's social cost and its people's CBF rows (>= -slack) at positions p0 -> p1."""
    dt = cfg.dt
    cost = ca.SX(0)
    rows = []
    for i in range(peds.shape[0]):
        q1 = peds[i, 0:2].T + (k + 1) * dt * peds[i, 2:4].T
        q0 = peds[i, 0:2].T + k * dt * peds[i, 2:4].T
        used = ca.if_else(peds[i, 4] > 0, 1, 0)
        d2 = ca.sumsqr(p1 - q1)
        pc = peds[i, 5]
        cost += (
            used
            * cfg.social_weight
            * (pc * ca.exp(-d2 / cfg.sigma_coop**2) + (1 - pc) * ca.exp(-d2 / cfg.sigma_noncoop**2))
        )
        h1 = ca.sqrt(d2 + 1e-9) - peds[i, 4]
        h0 = ca.sqrt(ca.sumsqr(p0 - q0) + 1e-9) - peds[i, 4]
        rows.append(used * (h1 - (1 - cfg.gamma) * h0))
    return cost, rows


def _wall_dtcbf(ca, p0, p1, segs, r_wall: float, gamma: float) -> list:
    """Hard DTCBF rows (>= 0), one per segment: the exact distance, no slack."""
    rows = []
    for j in range(segs.shape[0]):
        h1 = _segment_distance(ca, p1, segs[j, :]) - r_wall
        h0 = _segment_distance(ca, p0, segs[j, :]) - r_wall
        rows.append(h1 - (1 - gamma) * h0)
    return rows


def _segment_distance(ca, p, seg):
    """|p - the segment's closest point| in CasADi (smooth enough for IPOPT off the ends)."""
    a, b = seg[0:2].T, seg[2:4].T
    ab = b - a
    t = ca.fmin(1, ca.fmax(0, ca.dot(p - a, ab) / (ca.dot(ab, ab) + 1e-12)))
    return ca.sqrt(ca.sumsqr(p - (a + t * ab)) + 1e-9)


def bench_mpc(
    horizons: list[int],
    n_states: int,
    ipopt_states: int,
    seed: int,
    no_filter: bool,
    out: Path | None,
    scenario: Scenario | None = None,
) -> dict[str, Any]:
    cfg = MpcConfig()
    if no_filter:
        cfg = dataclasses.replace(cfg, cbf_range=math.inf, reach_buffer=math.inf)
    sc = scenario or BUILTIN["mid"]
    states = sample_states(n_states, seed, [scenario] if scenario else None)
    try:
        import casadi  # noqa: F401

        have_casadi = ipopt_states > 0
    except ImportError:
        have_casadi = False
    rows = []
    all_times: dict[int, np.ndarray] = {}
    for h in tracked(horizons, "bench-mpc"):
        mpc = MpcController(sc.robot, sc.humans.radius, cfg)
        as_planned = WallsAsPlanned(sc, cfg)
        times, n_in_qp, n_walls, fails = [], [], [], 0
        last_ep = -1
        sols = []
        for st in states:
            if st.episode != last_ep:
                mpc.reset()
                last_ep = st.episode
            goal, walls = as_planned(st, h)
            zeros = np.zeros(st.pos.shape[0])
            r = mpc.solve(st.robot, goal, st.pos, st.vel, zeros, h, walls=walls)
            n_walls.append(0 if walls is None else len(walls))
            times.append(r.solve_ms)
            n_in_qp.append(r.n_peds)
            fails += int(not r.ok)
            sols.append(r)
        arr = np.asarray(times)
        all_times[h] = arr
        row: dict[str, Any] = {
            "horizon": h,
            "states": len(states),
            "median_ms": float(np.median(arr)),
            "p99_ms": float(np.percentile(arr, 99)),
            "max_ms": float(arr.max()),
            "mean_peds_in_qp": float(np.mean(n_in_qp)),
            "mean_walls_near": float(np.mean(n_walls)),
            "solver_failures": fails,
        }
        if have_casadi:
            row.update(_compare_ipopt(h, states, sols, cfg, sc, ipopt_states))
        rows.append(row)
    res: dict[str, Any] = {"scenario": sc.name if scenario else "low, mid, high",
                           "filter": not no_filter, "humans": 20, "rows": rows,
                           "full_step": [bench_full_step(states, h, cfg, sc) for h in horizons]}  # fmt: skip
    if out is not None:
        _plot(all_times, out)
        res["figure"] = str(out)
    return res


def bench_full_step(states: list[State], h: int, cfg: MpcConfig, sc: Scenario) -> dict[str, Any]:
    """The whole controller step as it runs: the track filter (on tracks with the issue's
    0.1 m / 0.2 m/s noise), the shipped default predictor (`DEFAULT_PREDICTOR`, what `ours`
    runs; `social` is timed beside it) over the foresight look-ahead, the foresight
    search, and the QP built and solved around its plan (every human visible)."""
    from ohsn_common.mpc.foresight import Foresight
    from ohsn_common.predict.registry import DEFAULT_PREDICTOR, make_predictor
    from ohsn_common.tracking.filter import TrackFilter

    mpc = MpcController(sc.robot, sc.humans.radius, cfg)
    fs = Foresight(sc.robot, sc.humans.radius, dt=cfg.dt)
    as_planned = WallsAsPlanned(sc, cfg)
    pred = make_predictor(DEFAULT_PREDICTOR, sc)
    social = make_predictor("social", sc)  # timed too: the heavier one, among walls even more
    parts: dict[str, list[float]] = {
        "filter": [], "predict": [], "foresight": [], "qp": [], "total": [], "social_predict": []
    }  # fmt: skip
    tracks = TrackFilter()  # its defaults: a tracker with 0.1 m and 0.2 m/s noise
    noise = np.random.default_rng(0)
    last_ep, k = -1, 0
    for st in states:
        if st.episode != last_ep:
            mpc.reset()
            fs.reset()
            tracks.reset()
            last_ep, k = st.episode, 0
        n = st.pos.shape[0]
        p = np.full(n, 0.5)
        raw = Observation(k * cfg.dt, np.arange(n), st.pos + noise.normal(0, 0.1, (n, 2)),
                          st.vel + noise.normal(0, 0.2, (n, 2)), walls=st.walls)  # fmt: skip
        k += 1
        x0 = np.array([st.robot.x, st.robot.y, st.robot.theta])
        tf = time.perf_counter()
        obs = tracks.step(raw)
        t0 = time.perf_counter()
        goal, walls_look = as_planned(st, fs.cfg.steps)  # the route: timed with the prediction
        walls = as_planned.planner.near_walls(st.robot, h)
        plan_pos = fs.previous_plan(fs.cfg.steps)
        robot_plan = (
            st.robot.position[None] if plan_pos is None else np.vstack([x0[None, :2], plan_pos])
        )
        prediction = pred.predict(st.robot, obs, p, robot_plan, max(h, fs.cfg.steps))
        prediction = prediction.with_track_uncertainty(obs.cov)
        if walls_look is not None:  # margins beside walls, as Planner.step (timed here too)
            caps = as_planned.planner.pass_caps(st.robot, goal, prediction, walls_look)
            prediction = prediction.with_pass_cap(caps)
        t1 = time.perf_counter()
        margin = sc.robot.radius + sc.humans.radius + cfg.d_safety(p)
        plan = fs.plan(x0, st.robot.v, goal, prediction, margin, None, None, walls_look)
        t2 = time.perf_counter()
        mpc.solve(st.robot, goal, obs.pos, obs.vel, p, h, prediction, plan, walls)
        t3 = time.perf_counter()
        social.predict(st.robot, obs, p, robot_plan, max(h, fs.cfg.steps))
        parts["social_predict"].append(1e3 * (time.perf_counter() - t3))
        for part, v in (
            ("filter", t0 - tf),
            ("predict", t1 - t0),
            ("foresight", t2 - t1),
            ("qp", t3 - t2),
            ("total", t3 - tf),
        ):
            parts[part].append(1e3 * v)
    return {"horizon": h, "states": len(states), "predictor": DEFAULT_PREDICTOR} | {
        k: {"median_ms": float(np.median(v)), "p99_ms": float(np.percentile(v, 99))}
        for k, v in parts.items()
    }


def _compare_ipopt(h, states, sols, cfg: MpcConfig, sc, n_cmp: int) -> dict[str, Any]:
    """The QP's solution against IPOPT's on the same nonlinear problem, in both modes: toward
    the goal from the last solution (the paper's MPC) and tracking a foresight plan (ours).
    Among walls both get the walls the planner would hand the MPC (IPOPT: exact distances)."""
    nlps: dict[int, IpoptMpc] = {}  # by the number of wall slots
    r_wall = sc.robot.radius + cfg.wall_margin
    out: dict[str, Any] = {}
    step = max(1, len(states) // n_cmp)
    for mode in ("goal", "foresight"):
        ratios, gaps, ip_ms, wall_gaps = [], [], [], []
        as_planned = WallsAsPlanned(sc, cfg)
        for st, r in list(zip(states, sols))[::step][:n_cmp]:
            mpc = MpcController(sc.robot, sc.humans.radius, cfg)
            x0 = np.array([st.robot.x, st.robot.y, st.robot.theta])
            n = st.pos.shape[0]
            full = Prediction(constant_velocity(st.pos, st.vel, 24, cfg.dt), np.zeros((n, 25)),
                              cfg.dt)  # fmt: skip
            goal, walls = as_planned(st, h)
            plan = None
            if mode == "foresight":
                plan = _foresight_plan(st, goal, full, as_planned(st, 24)[1], sc, cfg)
                r = mpc.solve(st.robot, goal, st.pos, st.vel, np.zeros(n), h, full, plan, walls)
            if not r.ok:
                continue
            sel, coop = mpc.select(x0, full.head(h), np.zeros(n), h)
            pos = sel.pos[:, 0]
            vel = (sel.pos[:, 1] - sel.pos[:, 0]) / cfg.dt if len(sel) else np.zeros((0, 2))
            radius = sc.robot.radius + sc.humans.radius + cfg.d_safety(coop)
            _, target, w_target = mpc.targets(x0, st.robot, goal, h, plan)
            slots = 0 if walls is None else WALL_SLOTS
            if slots not in nlps:
                nlps[slots] = IpoptMpc(h, 20, cfg, sc.robot.accel_max, slots, r_wall)
            p = nlps[slots].params(st.robot, target, w_target, pos, vel, radius, coop, walls)
            solved = _ipopt_and_qp_costs(nlps[slots], st.robot, sc.robot, x0, p, r.inputs)
            if solved is None:
                continue
            t_ip, j_ip, j_qp = solved
            ip_ms.append(t_ip)
            ratios.append(t_ip / max(r.solve_ms, 1e-6))
            gaps.append((j_qp - j_ip) / max(abs(j_ip), 1e-9))
            if walls is not None and len(walls):
                wall_gaps.append(_wall_clearance(r.inputs, x0, cfg.dt, walls) - r_wall)
        key = "" if mode == "goal" else "fs_"
        if not ratios:
            out[f"{key}ipopt_compared"] = 0
            continue
        out |= {
            f"{key}ipopt_compared": len(ratios),
            f"{key}ipopt_median_ms": float(np.median(ip_ms)),
            f"{key}speed_ratio_median": float(np.median(ratios)),
            f"{key}cost_gap_median": float(np.median(gaps)),
            f"{key}cost_gap_p90": float(np.percentile(gaps, 90)),
        }
        if wall_gaps:  # the QP's linearised rows against the exact walls: < 0 would be a breach
            out[f"{key}qp_wall_clearance_min_m"] = float(np.min(wall_gaps))
    return out


def _foresight_plan(st: State, goal, full: Prediction, walls_look, sc: Scenario, cfg: MpcConfig):
    from ohsn_common.mpc.foresight import Foresight

    x0 = np.array([st.robot.x, st.robot.y, st.robot.theta])
    margin = sc.robot.radius + sc.humans.radius + cfg.d_safety(np.zeros(st.pos.shape[0]))
    fs = Foresight(sc.robot, sc.humans.radius, dt=cfg.dt)
    return fs.plan(x0, st.robot.v, goal, full, margin, None, None, walls_look)


def _ipopt_and_qp_costs(nlp: IpoptMpc, robot: RobotState, rc, x0, p, qp_inputs):
    """IPOPT's solve (ms), its cost and the QP solution's cost on the NLP; None if it failed."""
    lo, hi = nlp.bounds(robot, rc)
    z0 = nlp.pack(np.tile([robot.v, robot.omega], (nlp.h, 1)), x0, p)
    t0 = time.perf_counter()
    sol = nlp.solver(x0=z0, p=p, lbx=lo, ubx=hi, lbg=nlp.lbg, ubg=nlp.ubg)
    t_ip = (time.perf_counter() - t0) * 1e3
    if not nlp.solver.stats()["success"]:
        return None
    return t_ip, float(nlp.f(sol["x"], p)), float(nlp.f(nlp.pack(qp_inputs, x0, p), p))


WALL_SLOTS = 16  # IPOPT's wall segments (the most near the robot in the suite's maps is ~12)


def _wall_clearance(inputs: np.ndarray, x0: np.ndarray, dt: float, walls: np.ndarray) -> float:
    """The least distance of the QP's planned positions (its nonlinear roll-out) to the walls."""
    from ohsn_common.maps.geometry import point_wall_distance

    segs = np.ascontiguousarray(walls, dtype=float)
    return min(point_wall_distance(float(p[0]), float(p[1]), segs)
               for p in rollout(x0, inputs, dt)[1:, :2])  # fmt: skip


def _plot(times: dict[int, np.ndarray], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5))
    hs = sorted(times)
    ax.boxplot([times[h] for h in hs], positions=hs, showfliers=False)
    ax.plot(hs, [np.percentile(times[h], 99) for h in hs], "r.", label="p99")
    ax.axhline(1.0, ls="--", color="gray", lw=1, label="median target (h = 10)")
    ax.axhline(3.0, ls=":", color="gray", lw=1, label="p99 target (h = 10)")
    ax.set_xlabel("horizon h")
    ax.set_ylabel("build + solve [ms]")
    ax.set_title("MPC step time, 20 humans, states from real episodes")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def format_rows(res: dict[str, Any]) -> str:
    head = ("| h | median ms | p99 ms | max ms | peds in QP | failures | IPOPT ms | IPOPT/ours "
            "| cost gap (median, p90) | with foresight plan: cost gap (median, p90) |\n"
            "|---|---|---|---|---|---|---|---|---|---|\n")  # fmt: skip
    lines = []
    for r in res["rows"]:
        ip = (
            f"{r['ipopt_median_ms']:.1f} | {r['speed_ratio_median']:.0f}x | "
            f"{100 * r['cost_gap_median']:+.2f} %, {100 * r['cost_gap_p90']:+.2f} %"
            if r.get("ipopt_compared")
            else "— | — | —"
        )
        ip += (
            f" | {100 * r['fs_cost_gap_median']:+.2f} %, {100 * r['fs_cost_gap_p90']:+.2f} %"
            if r.get("fs_ipopt_compared")
            else " | —"
        )
        lines.append(
            f"| {r['horizon']} | {r['median_ms']:.3f} | {r['p99_ms']:.3f} | {r['max_ms']:.3f} "
            f"| {r['mean_peds_in_qp']:.1f} | {r['solver_failures']} | {ip} |"
        )
    out = (
        f"States from {res.get('scenario', 'low, mid, high')}.\n\n" + head + "\n".join(lines) + "\n"
    )
    for r in res["rows"]:
        if r.get("mean_walls_near"):
            gaps = [
                r[k] for k in ("qp_wall_clearance_min_m", "fs_qp_wall_clearance_min_m") if k in r
            ]
            out += (f"h = {r['horizon']}: {r['mean_walls_near']:.1f} wall segments near the robot "
                    "per state (hard rows: the 4 nearest each stage)"
                    + (f"; the QP's planned positions keep >= {min(gaps):+.3f} m beyond the robot's "
                       "wall margin from the exact walls (IPOPT's states)" if gaps else "")
                    + "\n")  # fmt: skip
    if res.get("full_step"):
        pred = res["full_step"][0]["predictor"]
        out += (f"\nWhole step (track filter + {pred} prediction over 6 s + foresight + QP), 20 "
                "humans; median / p99 ms (`social` prediction timed beside it, not in the total):"
                "\n\n| h | total | track filter | predict | foresight | QP | social predict |"
                "\n|---|---|---|---|---|---|---|\n")  # fmt: skip
        for r in res["full_step"]:
            out += (f"| {r['horizon']} | {r['total']['median_ms']:.2f} / {r['total']['p99_ms']:.2f} | "
                    + " | ".join(f"{r[k]['median_ms']:.2f} / {r[k]['p99_ms']:.2f}"
                                 for k in ("filter", "predict", "foresight", "qp", "social_predict"))
                    + " |\n")  # fmt: skip
    return out
