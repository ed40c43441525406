"""`ohsn up PROFILE`: start a deploy profile's services, supervise them, stop them together.

A profile (deploy/profiles/<name>.toml) lists the services a host runs and
their parameters ([robot], [humans], [orca], [mpc], [fallback]: ohsn_common/params.py),
written to the run folder's params.toml for the services that read them; with the
simulator as source the scenario's robot, people and time step win over the profile's.
Each service is a process; one that dies is restarted after a short back-off
(0.25 s, doubling to at most 2 s, forgiven after 5 s up: a message every few
seconds must not keep a service down), with a clear log line per event, unless
its entry says `restart = "never"`: then its exit stops the profile. A
restarted recorder writes a new segment, a restarted simulator continues after
the episodes already in results.json. One that exits with a user error (code 2) stops the
profile with its message. When the profile's `main` service finishes by
itself (the simulator's episodes are done), everything is stopped and the
episode metrics and the recording's path are printed. Ctrl-C stops it all.
"""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ohsn_common import paths
from ohsn_common.dataconf import load_toml
from ohsn_common.errors import ConfigError, OhsnError
from ohsn_common.launch import links
from ohsn_common.launch.cpus import available_cpus, check_cpus, place
from ohsn_common.launch.resolve import resolve_params
from ohsn_common.params import TABLES, ServiceParams, params_from, write
from ohsn_common.topics import check_robot_id

SERVICES = ("router", "sim_source", "ros2_bridge", "coop_inference", "horizon_policy", "mpc",
            "recorder")  # fmt: skip
# Names a profile may still hold from before a service was split or renamed: what to write now.
RENAMED = {
    "perception": '"sim_source" (the simulator; an ETH/UCY .txt is a --scenario) or "ros2_bridge" '
    "(a real robot); drop --source. A recording is replayed by `ohsn replay FILE.rrd`",
}
LOCKSTEP_AWARE = ("coop_inference", "horizon_policy", "mpc")
# They take --params FILE (ohsn_common/params.py); sim_source reads [ros2] with --ros2-robot.
PARAMS_AWARE = ("coop_inference", "horizon_policy", "mpc", "ros2_bridge", "sim_source")
SERVICE_KEYS = ("name", "args", "main", "offboard", "restart", "cpus")
RESTART = ("always", "never")
STOP_GRACE_S = 3.0
BACKOFF_S = (0.25, 0.5, 1.0, 2.0)
FORGIVE_S = 5.0  # up this long: earlier crashes are forgiven (the back-off starts again)


@dataclass
class ServiceSpec:
    name: str
    args: list[str]
    main: bool = False
    offboard: bool = False  # runs as a workstation's service does: a client of the off-board link
    restart: str = "always"  # or "never": its exit stops the profile
    cpus: tuple[int, ...] | None = None  # its own CPUs; None: those nobody claimed (cpus.py)


@dataclass
class Profile:
    name: str
    zenoh: str
    clock: str
    services: list[ServiceSpec]
    offboard_listen: str | None = None  # with --secure: the router's mTLS endpoint for other hosts
    params: ServiceParams = field(default_factory=ServiceParams)

    def has(self, name: str) -> bool:
        return any(s.name == name for s in self.services)


def load_profile(spec: str) -> Profile:
    path = Path(spec)
    if path.suffix != ".toml":
        path = paths.deploy_dir() / "profiles" / f"{spec}.toml"
    if not path.exists():
        known = sorted(p.stem for p in (paths.deploy_dir() / "profiles").glob("*.toml"))
        raise ConfigError(
            f"no deploy profile {spec!r} (known: {', '.join(known)}; or a path to a .toml)"
        )
    data = load_toml(path)
    allowed = ("zenoh", "clock", "service", "offboard_listen", *TABLES)
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise ConfigError(f"{path}: {unknown[0]}: unknown field (known: {', '.join(allowed)})")
    services = [
        service_spec(f"{path}: service[{i}]", s) for i, s in enumerate(data.get("service", []))
    ]
    params = params_from({k: data[k] for k in TABLES if k in data}, str(path))
    clock = data.get("clock", "realtime")
    if clock not in ("lockstep", "realtime"):
        raise ConfigError(f"{path}: clock must be lockstep or realtime")
    offboard_listen = data.get("offboard_listen")
    if offboard_listen is not None:
        links.parse_endpoint(str(offboard_listen), f"{path}: offboard_listen")
    zenoh = str(data.get("zenoh", "local"))
    return Profile(path.stem, zenoh, clock, services, offboard_listen, params)


def service_spec(where: str, s: Any) -> ServiceSpec:
    """One [[service]] entry, as strictly as the parameter tables: a typo is an error."""
    if isinstance(s, dict) and s.get("name") in RENAMED:
        raise ConfigError(
            f"{where}: there is no {s['name']!r} service any more; name = {RENAMED[s['name']]}"
        )
    if not isinstance(s, dict) or s.get("name") not in SERVICES:
        raise ConfigError(f"{where}.name must be one of {', '.join(SERVICES)}")
    unknown = sorted(set(s) - set(SERVICE_KEYS))
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}: unknown field (known: {', '.join(SERVICE_KEYS)})")
    args = s.get("args", [])
    if not isinstance(args, list) or not all(isinstance(a, str) for a in args):
        raise ConfigError(f"{where}.args must be a list of strings")
    if s["name"] == "router" and "--listen" in args:
        raise ConfigError(
            f"{where}: the router's endpoints come from --port and offboard_listen, not --listen"
        )
    for key in ("main", "offboard"):
        if not isinstance(s.get(key, False), bool):
            raise ConfigError(f"{where}.{key} must be true or false")
    if s.get("restart", "always") not in RESTART:
        raise ConfigError(f"{where}.restart must be one of {', '.join(RESTART)}")
    cpus = check_cpus(s["cpus"], f"{where}.cpus") if "cpus" in s else None
    return ServiceSpec(s["name"], list(args), s.get("main", False), s.get("offboard", False),
                       s.get("restart", "always"), cpus)  # fmt: skip


@dataclass
class Proc:
    spec: ServiceSpec
    cmd: list[str]
    log_path: Path
    popen: subprocess.Popen | None = None
    restarts: int = 0
    next_start: float = 0.0
    started: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    def start(self) -> None:
        with open(self.log_path, "ab") as fh:  # the child keeps its own copy of the descriptor
            self.popen = subprocess.Popen(
                self.cmd, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True
            )
        self.started = time.monotonic()

    def alive(self) -> bool:
        return self.popen is not None and self.popen.poll() is None


def say(text: str) -> None:
    # stderr: the supervisor's messages are a log; stdout stays free for results (--json).
    print(f"[ohsn up] {text}", file=sys.stderr, flush=True)


def plan_links(profile: Profile, opts: dict[str, Any]) -> links.Links:
    check_robot_id(opts["robot_id"])
    offboard = any(s.offboard for s in profile.services) or not profile.has("router")
    return links.plan(profile.has("router"), offboard, profile.offboard_listen, opts)


def link_args(spec: ServiceSpec, profile: Profile, plan: links.Links) -> list[str]:
    """--zenoh / --listen / --connect / --secure of one service (see ohsn_common/launch/links.py)."""
    if spec.name == "router":
        out = ["--zenoh", "router"]
        for ep in plan.router_listen:
            out += ["--listen", str(ep)]
        return out + (["--secure", str(plan.secure)] if plan.secure else [])
    if not (spec.offboard or not plan.start_router):  # onboard: the router's loopback listener
        return ["--zenoh", profile.zenoh, "--connect", str(plan.onboard)]
    # An off-board service, or any service joining a router it did not start (--connect).
    zenoh = "workstation" if spec.offboard else profile.zenoh
    out = ["--zenoh", zenoh, "--connect", str(plan.offboard)]
    return out + (["--secure", str(plan.secure)] if plan.secure else [])


def started_specs(profile: Profile, plan: links.Links) -> list[ServiceSpec]:
    """The services this launcher starts: no router when joining one on purpose (--connect)."""
    return [s for s in profile.services if s.name != "router" or plan.start_router]


def cpu_placement(profile: Profile, plan: links.Links) -> tuple[dict[str, tuple[int, ...]], str]:
    """Each started service's CPUs, and the banner's line about them (launch/cpus.py)."""
    return place([(s.name, s.cpus) for s in started_specs(profile, plan)], available_cpus())


def build_commands(
    profile: Profile, opts: dict[str, Any], run_dir: Path, plan: links.Links | None = None
) -> list[Proc]:
    plan = plan or plan_links(profile, opts)
    placed, _ = cpu_placement(profile, plan)
    procs = []
    for spec in started_specs(profile, plan):
        cmd = [sys.executable, "-m", f"services.{spec.name}", "--robot-id", opts["robot_id"]]
        cmd += link_args(spec, profile, plan) + spec.args
        if spec.name in placed:
            cmd += ["--cpus", ",".join(map(str, placed[spec.name]))]
        if spec.name in LOCKSTEP_AWARE and opts["clock"] == "lockstep":
            cmd.append("--lockstep")
        if spec.name in PARAMS_AWARE and opts.get("params"):
            cmd += ["--params", str(opts["params"])]
        if spec.name == "horizon_policy" and opts.get("fixed_horizon"):
            cmd += ["--fixed", str(opts["fixed_horizon"])]
        if spec.name == "sim_source":
            cmd += ["--clock", opts["clock"], "--results", str(run_dir / "results.json")]
            # the stages, and the ROS 2 bridge when the simulator plays a ROS robot for it
            waits = (*LOCKSTEP_AWARE, "ros2_bridge")
            stages = [x.name for x in profile.services if x.name in waits]
            if stages:
                cmd += ["--wait-for", ",".join(stages)]
            for flag in ("scenario", "frame_period", "seed", "episodes", "first"):
                if opts.get(flag) is not None:
                    cmd += [f"--{flag.replace('_', '-')}", str(opts[flag])]
            if opts.get("forever"):
                cmd.append("--forever")
        if spec.name == "recorder":
            cmd += ["--out", str(opts["recording"])]
        procs.append(Proc(spec, cmd, run_dir / f"{spec.name}.log"))
    return procs


def stop_all(procs: list[Proc]) -> None:
    for p in procs:
        if p.alive():
            assert p.popen is not None  # alive() says so
            p.popen.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + STOP_GRACE_S
    for p in procs:
        if p.popen is None:
            continue
        try:
            p.popen.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            say(f"{p.spec.name} did not stop within {STOP_GRACE_S:.0f} s: killed")
            p.popen.kill()
            p.popen.wait()


def up(profile_spec: str, opts: dict[str, Any]) -> int:
    return run_profile(load_profile(profile_spec), opts)[0]


def bench_stack(opts: dict[str, Any]) -> dict[str, Any]:
    """`ohsn bench-stack`: the four processes of docs/design.md §6 (+ router); tracks -> cmd_vel.

    Realtime (the default) the MPC answers each Tracks message with the freshest stage
    outputs it has; lockstep it waits for the outputs answering that very message, so the
    latency spans the whole chain (Stage I, Stage II, MPC) and every hop between them.
    With opts["secure"] (a certificate directory) the split deployment on one host: the
    inference services are workstation clients over mTLS through the router's ACL.
    """
    secure = bool(opts.get("secure"))
    opts["clock"] = opts.get("clock") or "realtime"
    cpus = {s.name: s.cpus for s in load_profile("local").services}  # measure what users run
    profile = Profile("bench-stack" + ("-secure" if secure else ""), "local", opts["clock"], [
        ServiceSpec("router", []), ServiceSpec("coop_inference", [], offboard=secure),
        ServiceSpec("horizon_policy", [], offboard=secure),
        ServiceSpec("mpc", ["--no-rehearsal"] if opts.get("no_rehearsal") else [], cpus=cpus["mpc"]),
        ServiceSpec("sim_source", [], main=True, cpus=cpus["sim_source"]),
    ], offboard_listen=f"tls/127.0.0.1:{opts['port'] + 1}" if secure else None)  # fmt: skip
    code, run_dir = run_profile(profile, opts, record=False)
    results = run_dir / "results.json"
    if code != 0 or not results.exists():
        raise OhsnError(f"bench-stack failed (exit {code}); see the logs in {run_dir}")
    res = json.loads(results.read_text())
    return {"latency": res["latency"], "summary": res["summary"], "run_dir": str(run_dir),
            "link": "mtls" if secure else "plain"}  # fmt: skip


def run_profile(profile: Profile, opts: dict[str, Any], record: bool = True) -> tuple[int, Path]:
    if not record:
        services = [s for s in profile.services if s.name != "recorder"]
        profile = dataclasses.replace(profile, services=services)
    opts.setdefault("clock", profile.clock)
    opts["clock"] = opts["clock"] or profile.clock
    plan = plan_links(profile, opts)  # a user's mistake stops us here, before anything starts
    if plan.start_router:
        links.check_ports_free(plan)
    else:
        ours = [s.name for s in profile.services if s.name != "router"]
        links.check_no_twin(plan, opts["robot_id"], ours)
    params, params_note = resolve_params(profile, opts)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    run = f"{stamp}-{profile.name}-{opts['robot_id']}"
    for i in range(1, 1000):  # two runs in the same second must not share results or recordings
        if not paths.runs("up", run).exists():
            break
        run = f"{stamp}-{profile.name}-{opts['robot_id']}-{i}"
    run_dir = paths.runs("up", run)
    run_dir.mkdir(parents=True, exist_ok=True)
    opts["recording"] = paths.recordings() / f"{run}.rrd"
    opts["params"] = write(params, run_dir / "params.toml")
    procs = build_commands(profile, opts, run_dir, plan)
    main = next((p for p in procs if p.spec.main), None)
    interrupted = False

    def on_sigint(*_):
        nonlocal interrupted
        interrupted = True

    old = signal.signal(signal.SIGINT, on_sigint)
    signal.signal(signal.SIGTERM, on_sigint)
    say(
        f"profile {profile.name} ({opts['clock']} clock), robot {opts['robot_id']}; logs in {run_dir}/"
    )
    say(plan.banner())
    _, placement = cpu_placement(profile, plan)
    if placement:
        say(placement)
    say(f"{params_note} (all of them: {opts['params']})")
    try:
        for p in procs:
            p.start()
            assert p.popen is not None  # start() sets it
            say(f"started {p.spec.name} (pid {p.popen.pid})")
            if p.spec.name == "router":
                links.wait_router(p, plan, 15.0)
        code = supervise(procs, main, lambda: interrupted)
    finally:
        stop_all(procs)
        signal.signal(signal.SIGINT, old)
    say("all services stopped")
    report(run_dir, opts)
    return code, run_dir


def supervise(procs: list[Proc], main: Proc | None, interrupted) -> int:
    while not interrupted():
        time.sleep(0.1)
        now = time.monotonic()
        for p in procs:
            if p.alive():
                if now - p.started > FORGIVE_S:
                    p.restarts = 0
                continue
            if p.popen is not None and p.next_start == 0.0:
                code = p.popen.returncode
                if p is main and code == 0:
                    say(f"{p.spec.name} finished")
                    return 0
                if code == 2:
                    tail = (
                        p.log_path.read_text(errors="replace").strip().splitlines()[-1:]
                        if p.log_path.exists()
                        else []
                    )
                    say(f"{p.spec.name} refused to start: {tail[0] if tail else 'see its log'}")
                    return 2
                if p.spec.restart == "never":
                    say(f'{p.spec.name} exited with code {code} and has restart = "never": '
                        f"stopping the profile (see {p.log_path})")  # fmt: skip
                    return 1
                delay = BACKOFF_S[min(p.restarts, len(BACKOFF_S) - 1)]
                say(
                    f"{p.spec.name} exited with code {code}; restarting in {delay:.2f} s (see {p.log_path})"
                )
                p.next_start = now + delay
            elif p.next_start and now >= p.next_start:
                p.restarts += 1
                p.next_start = 0.0
                p.start()
                assert p.popen is not None  # start() sets it
                say(f"restarted {p.spec.name} (pid {p.popen.pid}, restart #{p.restarts})")
    say("interrupted")
    return 130


def report(run_dir: Path, opts: dict[str, Any]) -> None:
    results = run_dir / "results.json"
    if results.exists():
        from ohsn_common.sim.metrics import markdown_table

        res = json.loads(results.read_text())
        print(markdown_table([res["summary"]]), file=sys.stderr)
        lat = res.get("latency", {})
        if lat.get("answered"):
            say(f"tracks -> cmd_vel: p50 {lat['p50_ms']:.2f} ms, p99 {lat['p99_ms']:.2f} ms, "
                f"max {lat['max_ms']:.2f} ms, loss {100 * lat['loss']:.2f} % ({opts['clock']} clock)")  # fmt: skip
        say(f"metrics: {results}")
    rec = opts.get("recording")
    if rec and Path(rec).exists():
        from ohsn_common.recording import segments

        files = segments(Path(rec))
        more = (
            f" (+ {len(files) - 1} later segments after restarts: {files[-1].name}, ...)"
            if len(files) > 1
            else ""
        )
        say(
            f"recording: {rec}{more}  (open with `rerun {rec}`, republish with `ohsn replay {rec}`)"
        )
