"""What a cluster worker needs from the driver's disk, sent through Ray's object store.

A node of a cluster has the `ohsn` package but not the driver's files: the weights the
driver would load (its own training runs, `$OHSN_HOME/weights`, may differ from what a node
has installed), recorded people (ETH/UCY files) and map files (YAML and image) its scenarios
name. The driver reads them once into a `Payload`; a worker writes it into a private
folder once and rewrites each job's scenarios to point there. Results do not change: a
scenario's identity (and every seed drawn from it) is its files' content, not their paths.
"""

from __future__ import annotations

import dataclasses
import hashlib
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ohsn_common import paths
from ohsn_common.errors import ConfigError
from ohsn_common.sim.config import Scenario

# The shipped files a policy or predictor can read (paths.shipped decides which copy).
WEIGHTS_DIR = paths.PACKAGE / "weights"
SHIPPED_SUFFIXES = (".pt", ".json")


@dataclass(frozen=True)
class Payload:
    weights: dict[str, bytes] = field(default_factory=dict)  # file name -> bytes
    # the driver's path of a recording or map -> {relative path: bytes}; for a map its YAML
    # first, then its image where the YAML names it relative to itself
    files: dict[str, dict[str, bytes]] = field(default_factory=dict)

    @property
    def nbytes(self) -> int:
        return sum(map(len, self.weights.values())) + sum(
            len(b) for f in self.files.values() for b in f.values()
        )


def scenarios_in(obj: Any) -> list[Scenario]:
    """Every Scenario inside a job (tuples, lists, dicts and dataclasses are searched)."""
    if isinstance(obj, Scenario):
        return [obj]
    if isinstance(obj, (tuple, list)):
        return [sc for x in obj for sc in scenarios_in(x)]
    if isinstance(obj, dict):
        return [sc for x in obj.values() for sc in scenarios_in(x)]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return [sc for f in dataclasses.fields(obj) for sc in scenarios_in(getattr(obj, f.name))]
    return []


def collect(jobs: list[Any]) -> Payload:
    weights = {
        p.name: paths.shipped(p).read_bytes()
        for p in sorted(WEIGHTS_DIR.iterdir())
        if p.suffix in SHIPPED_SUFFIXES
    }
    files: dict[str, dict[str, bytes]] = {}
    for sc in {id(sc): sc for job in jobs for sc in scenarios_in(job)}.values():
        if sc.humans_source == "recorded" and sc.recorded.file not in files:
            rec = Path(sc.recorded.file)
            files[sc.recorded.file] = {rec.name: _read(rec)}
        if sc.map.file and sc.map.file not in files:
            files[sc.map.file] = _map_files(Path(sc.map.file))
    return Payload(weights, files)


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None


def _map_files(yaml: Path) -> dict[str, bytes]:
    """The YAML and its image, the image under the name the YAML gives it (the YAML's bytes are
    the map's identity, so they travel unchanged, and the name must work on any node)."""
    from ruamel.yaml import YAML

    from ohsn_common.maps.ros import read_yaml

    meta = read_yaml(yaml)  # a bad map is refused here, with the map's own message
    name = Path(YAML(typ="safe", pure=True).load(yaml.read_bytes())["image"])
    if name.is_absolute() or ".." in name.parts:
        raise ConfigError(
            f"{yaml}: its image {name} is not beside it or below it, so it cannot be sent to a "
            "cluster's nodes: put the image in the map's folder and name it relative to the YAML"
        )
    return {yaml.name: _read(yaml), str(name): _read(meta.image)}


class Installed:
    """A payload written into a worker's private folder; `localize` rewrites jobs to it."""

    def __init__(self, payload: Payload, root: Path | None = None):
        self.root = root or Path(tempfile.mkdtemp(prefix="ohsn-payload-"))
        weights = self.root / "weights"
        weights.mkdir(parents=True, exist_ok=True)
        for name, data in payload.weights.items():
            (weights / name).write_bytes(data)
        self.local: dict[str, str] = {}
        for driver_path, members in payload.files.items():
            folder = self.root / hashlib.sha256(driver_path.encode()).hexdigest()[:16]
            for rel, data in members.items():
                (folder / rel).parent.mkdir(parents=True, exist_ok=True)
                (folder / rel).write_bytes(data)
            self.local[driver_path] = str(folder / next(iter(members)))
        paths.deliver_weights(weights)

    def remove(self) -> None:
        paths.deliver_weights(None)
        shutil.rmtree(self.root, ignore_errors=True)

    def localize(self, obj: Any) -> Any:
        """`obj` with every Scenario's recording and map pointing at this worker's copies."""
        if isinstance(obj, Scenario):
            return self._scenario(obj)
        if isinstance(obj, tuple):
            return tuple(self.localize(x) for x in obj)
        if isinstance(obj, list):
            return [self.localize(x) for x in obj]
        if isinstance(obj, dict):
            return {k: self.localize(v) for k, v in obj.items()}
        if dataclasses.is_dataclass(obj) and not isinstance(obj, type) and scenarios_in(obj):
            changes = {f.name: self.localize(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
            return dataclasses.replace(obj, **changes)
        return obj

    def _scenario(self, sc: Scenario) -> Scenario:
        if sc.humans_source == "recorded" and sc.recorded.file in self.local:
            sc = dataclasses.replace(
                sc, recorded=dataclasses.replace(sc.recorded, file=self.local[sc.recorded.file])
            )
        if sc.map.file in self.local:
            sc = dataclasses.replace(
                sc, map=dataclasses.replace(sc.map, file=self.local[sc.map.file])
            )
        return sc
