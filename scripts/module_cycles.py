#!/usr/bin/env python3
"""Fails when a crate's top-level modules depend on each other in a circle, or when a crate
depends on a vop crate that docs/architecture.md's table does not let it use.

    python3 scripts/module_cycles.py            # every crate under crates/

A module depends on another when its product code (test modules and comments left out) names
`crate::other`.
Sub-modules count as their top-level module (`detect/pyramid.rs` is `detect`). The crate layers
are the table's "may use" column ("all of the above": every crate in an earlier row; "all
libraries": every row before the binaries), checked against each Cargo.toml's `[dependencies]`:
the documented rule and the manifests cannot drift apart.
"""
import os
import re
import sys

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
TESTS = re.compile(r"^#\[cfg\(test\)\]\n(pub(\(crate\))? )?mod tests \{.*", re.M | re.S)
REF = re.compile(r"\bcrate::([a-z_][a-z0-9_]*)")


def product_code(path):
    """The file without its test module and its comments (doc links are not dependencies)."""
    with open(path) as f:
        text = f.read()
    text = TESTS.sub("", text)
    return "\n".join(line.split("//")[0] for line in text.splitlines())


def module_graph(src):
    graph = {}
    for dirpath, _, files in os.walk(src):
        for f in files:
            if not f.endswith(".rs"):
                continue
            rel = os.path.relpath(os.path.join(dirpath, f), src)
            top = rel.split(os.sep)[0].removesuffix(".rs")
            if top in ("lib", "main"):
                continue
            deps = {m for m in REF.findall(product_code(os.path.join(dirpath, f))) if m != top}
            graph.setdefault(top, set()).update(deps)
    return {m: {d for d in deps if d in graph} for m, deps in graph.items()}


def cycle(graph):
    """One circle of `graph` as a list of modules, or None."""
    state = {}

    def visit(m, path):
        state[m] = "open"
        for d in sorted(graph[m]):
            if state.get(d) == "open":
                return path[path.index(d):] + [d]
            if d not in state:
                found = visit(d, path + [d])
                if found:
                    return found
        state[m] = "done"
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m, [m])
            if found:
                return found
    return None


ROW = re.compile(r"^\| `(vop-[a-z]+)` \|.*\| ([^|]+) \|$")
CRATE = re.compile(r"vop-[a-z]+")


def allowed_crates(doc):
    """{crate: the vop crates it may use}, from the table of `doc` (docs/architecture.md)."""
    rows = []
    with open(doc) as f:
        for line in f:
            m = ROW.match(line.strip())
            if m:
                rows.append((m.group(1), m.group(2).strip()))
    allowed, before = {}, []
    for name, cell in rows:
        if cell.startswith("all of the above"):
            allowed[name] = set(before)
        elif cell.startswith("all libraries"):
            allowed[name] = {c for c in before if c not in ("vop-cli", "vop-py")}
        else:
            allowed[name] = set(CRATE.findall(cell))
        before.append(name)
    return allowed


def manifest_deps(toml):
    """The vop crates in `toml`'s [dependencies] table."""
    deps, inside = set(), False
    with open(toml) as f:
        for line in f:
            line = line.strip()
            if line.startswith("["):
                inside = line == "[dependencies]"
            elif inside:
                m = re.match(r"(vop-[a-z]+)\b", line)
                if m:
                    deps.add(m.group(1))
    return deps


def layer_errors(crates, doc):
    """One line per crate that uses a vop crate the table does not allow (or is not in it)."""
    allowed = allowed_crates(doc)
    out = []
    for c in sorted(os.listdir(crates)):
        toml = os.path.join(crates, c, "Cargo.toml")
        if not os.path.isfile(toml) or c == "vop-fuzz":  # fuzz targets: a workspace of their own
            continue
        if c not in allowed:
            out.append(f"{c}: not in docs/architecture.md's crate table")
            continue
        extra = sorted(manifest_deps(toml) - allowed[c])
        if extra:
            out.append(f"{c}: uses {', '.join(extra)}, which docs/architecture.md does not let it use")
    return out


def main():
    crates = os.path.join(ROOT, "crates")
    bad = 0
    for line in layer_errors(crates, os.path.join(ROOT, "docs", "architecture.md")):
        print(line)
        bad += 1
    for c in sorted(os.listdir(crates)):
        src = os.path.join(crates, c, "src")
        if not os.path.isdir(src):
            continue
        found = cycle(module_graph(src))
        if found:
            print(f"{c}: modules in a circle: {' → '.join(found)}")
            bad += 1
    if bad:
        sys.exit(1)
    print("module_cycles: no module depends on itself through others, in any crate; every crate "
          "uses only the crates docs/architecture.md lets it use")


if __name__ == "__main__":
    main()
