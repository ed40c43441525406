"""Where OHSN reads its deploy data and where it writes: the one place for both.

Deploy data (read): the launch profiles and Zenoh configs. They live in the repository's
top-level `deploy/`, where an operator looks for them; a wheel carries a copy as
`ohsn_common/deploy/` (see setup.py), because an installed package has no source tree.

Outputs (written): `runs/`, `recordings/`, `out/` and `.cache/` under one root,
`$OHSN_HOME`, else the current working directory (as before: `make demo` in a checkout
leaves them in the checkout). Nothing is ever written into an installed package: pip owns
those files, an upgrade would drop them, and site-packages may be read-only.
"""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent
HOME_ENV = "OHSN_HOME"


def source_root() -> Path | None:
    """The checkout this package is imported from (an editable install), else None."""
    root = PACKAGE.parent
    if (root / "pyproject.toml").is_file() and (root / "deploy").is_dir():
        return root
    return None


def deploy_dir() -> Path:
    """deploy/ of the checkout (the copy being edited), else the one inside the wheel."""
    root = source_root()
    return root / "deploy" if root is not None else PACKAGE / "deploy"


def home() -> Path:
    """The root of every output. Read on each call: a test or a parent process may set it.

    Unset, it is the relative path `.`, so messages keep naming `runs/up/...` as before.
    """
    env = os.environ.get(HOME_ENV)
    return Path(env).expanduser() if env else Path()


def runs(*parts: str) -> Path:
    """runs/<...>: training runs, `ohsn up` logs and results, fuzz runs."""
    return home().joinpath("runs", *parts)


def recordings() -> Path:
    """recordings/: the recorder's .rrd files."""
    return home() / "recordings"


def out(*parts: str) -> Path:
    """out/<...>: benchmark, sweep and evaluation results and figures."""
    return home().joinpath("out", *parts)


def cache(*parts: str) -> Path:
    """.cache/<...>: generated training data, reused across runs."""
    return home().joinpath(".cache", *parts)


def ship_path(shipped: Path) -> Path:
    """Where a command that replaces a shipped file (weights, the best fixed horizon) writes.

    From a source checkout: that file itself, to be reviewed and committed, which is how the
    shipped files are made. From an installed package: $OHSN_HOME/weights/<name> instead,
    never the package (see the module docstring); the caller says so.
    """
    return shipped if source_root() is not None else home() / "weights" / shipped.name


# Set on a cluster worker (ohsn_common/cluster/payload.py): the driver's weights, delivered
# through Ray's object store, win over whatever this node has installed.
_delivered: Path | None = None


def deliver_weights(folder: Path | None) -> None:
    """Read shipped files from `folder` first (None: stop)."""
    global _delivered
    _delivered = folder


def shipped(path: Path) -> Path:
    """The file to read for a shipped `path` (weights, the best fixed horizon): the driver's copy
    on a cluster worker, else the one `ship_path` wrote, if any, else `path` itself."""
    if _delivered is not None and (_delivered / path.name).exists():
        return _delivered / path.name
    mine = ship_path(path)
    return mine if mine.exists() else path
