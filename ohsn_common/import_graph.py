"""`ohsn imports`: the package import graph of the project, and its cycles (there must be none).

A node is a package of the library (`ohsn_common.sim`, `ohsn_common.mpc`, ...;
top-level modules count as their own node) or a service; an edge is any
import between two nodes, at module level or inside a function (a lazy
import is still a dependency). The rules of docs/design.md §4: no cycle; the
library never imports a service; services never import each other (they
share `services.common`).
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOTS = ("ohsn_common", "services")
SHARED_SERVICE_MODULES = ("services.common", "services.pairing", "services.track_filter")  # shared
# The protocol document's generator reads every service's pairing and timing constants, so that
# docs/protocol.md cannot drift from them; it is run, never imported by a service.
READS_EVERY_SERVICE = ("services.protocol_doc",)


def node_of(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] not in ROOTS:
        return None
    return ".".join(parts[:2]) if len(parts) > 1 else parts[0]


def graph(root: Path) -> dict[str, set[str]]:
    edges: dict[str, set[str]] = defaultdict(set)
    for top in ROOTS:
        for f in sorted((root / top).rglob("*.py")):
            mod = ".".join(f.relative_to(root).with_suffix("").parts)
            src = node_of(mod.removesuffix(".__init__"))
            if src is None:
                continue
            edges.setdefault(src, set())
            for n in ast.walk(ast.parse(f.read_text(), str(f))):
                names = []
                if isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
                    names = [n.module] + [f"{n.module}.{a.name}" for a in n.names]
                elif isinstance(n, ast.Import):
                    names = [a.name for a in n.names]
                for name in names:
                    dst = node_of(name)
                    if dst and dst != src and (dst in edges or _exists(root, dst)):
                        edges[src].add(dst)
    return dict(edges)


def _exists(root: Path, node: str) -> bool:
    p = root / Path(*node.split("."))
    return p.is_dir() or p.with_suffix(".py").exists()


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def violations(edges: dict[str, set[str]]) -> list[str]:
    """Edges against the rules: library -> service, service -> another service."""
    bad = []
    for src, dsts in sorted(edges.items()):
        for dst in sorted(dsts):
            if src.startswith("ohsn_common") and dst.startswith("services"):
                bad.append(f"{src} -> {dst}: the library imports a service")
            elif (
                src.startswith("services")
                and dst.startswith("services")
                and dst not in SHARED_SERVICE_MODULES
                and src not in READS_EVERY_SERVICE
            ):
                bad.append(f"{src} -> {dst}: a service imports another service")
    return bad


def report(root: Path) -> tuple[str, bool]:
    edges = graph(root)
    lines = [f"{src} -> {', '.join(sorted(d)) or '(nothing)'}" for src, d in sorted(edges.items())]
    cyc = cycles(edges)
    bad = violations(edges)
    lines.append("")
    lines.append("cycles: " + ("none" if not cyc else "; ".join(" <-> ".join(c) for c in cyc)))
    lines.append("rule violations: " + ("none" if not bad else ""))
    lines += [f"  {b}" for b in bad]
    return "\n".join(lines) + "\n", not cyc and not bad
