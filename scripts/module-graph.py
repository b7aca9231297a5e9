#!/usr/bin/env python3
"""The dependency graph among the top-level modules of the `brittlestar` crate.

Reads every `src/**/*.rs` file (not `lib.rs` or `main.rs`), strips comments and
string literals, and collects the paths that name another top-level module:
`crate::x...`, `use crate::{x, y::z}`, and `super::x` that climbs to the crate
root (inline `mod name { ... }` blocks are followed, so a test module's
`use super::*` stays inside its file). Prints one line per module with what it
depends on, then the cycles (strongly connected components of more than one
module).

Exits 1 when a cycle contains one of the guarded modules (`GUARDED` below, or
`--guard a,b,c`), 0 otherwise; other cycles are printed as warnings. It reads
files only; it must not change anything.

Usage: scripts/module-graph.py [--src DIR] [--guard a,b,c] [--why]
  --why   also print, for every edge, the first file and line that makes it.
"""

import argparse
import os
import re
import sys

GUARDED = [
    "config",
    "http",
    "daemon",
    "link",
    "sim",
    "primitives",
    "control",
    "status",
    "metrics",
    "pilot",
]

IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def strip(text):
    """Text with comments removed and string/char literal contents blanked,
    newlines kept so line numbers still hold."""
    out = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        nxt = text[i + 1] if i + 1 < n else ""
        if c == "/" and nxt == "/":
            j = text.find("\n", i)
            i = n if j < 0 else j
            continue
        if c == "/" and nxt == "*":
            depth, i = 1, i + 2
            while i < n and depth:
                if text.startswith("/*", i):
                    depth, i = depth + 1, i + 2
                elif text.startswith("*/", i):
                    depth, i = depth - 1, i + 2
                else:
                    if text[i] == "\n":
                        out.append("\n")
                    i += 1
            continue
        m = re.match(r'b?r(#*)"', text[i:i + 300]) if c in "rb" else None
        if m and (i == 0 or not (text[i - 1].isalnum() or text[i - 1] == "_")):
            end = '"' + m.group(1)
            j = text.find(end, i + m.end())
            j = n if j < 0 else j + len(end)
            out.append('""' + "\n" * text.count("\n", i, j))
            i = j
            continue
        if c == '"':
            j = i + 1
            while j < n and text[j] != '"':
                j += 2 if text[j] == "\\" else 1
            out.append('""' + "\n" * text.count("\n", i, j))
            i = j + 1
            continue
        if c == "'":
            # A char literal ('x', '\n', '\u{1F}'), or a lifetime ('a).
            m = re.match(r"'(\\.[^']*|[^\\'])'", text[i:i + 12])
            if m:
                out.append("' '")
                i += m.end()
                continue
        out.append(c)
        i += 1
    return "".join(out)


def module_path(rel):
    """`daemon/pilot.rs` -> ['daemon', 'pilot']; `vision/mod.rs` -> ['vision']."""
    parts = rel[:-3].split("/")
    if parts[-1] == "mod":
        parts.pop()
    return parts


def group_heads(body):
    """The first segment of each top-level item of a `{a, b::c, d::{e}}` group."""
    heads, depth, cur = [], 0, ""
    for ch in body:
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
        if ch == "," and depth == 0:
            heads.append(cur)
            cur = ""
        else:
            cur += ch
    heads.append(cur)
    out = []
    for h in heads:
        m = IDENT.match(h.strip())
        if m:
            out.append(m.group(0))
    return out


def closing(text, start):
    """Index of the `}` matching the `{` at `start`."""
    depth = 0
    for k in range(start, len(text)):
        if text[k] == "{":
            depth += 1
        elif text[k] == "}":
            depth -= 1
            if depth == 0:
                return k
    return len(text)


def references(text, path):
    """(target top-level module or None, line) for every crate/super path."""
    # Inline modules: ranges of text whose module path is longer than the file's.
    inline = []
    for m in re.finditer(r"\bmod\s+([A-Za-z_]\w*)\s*\{", text):
        inline.append((m.end() - 1, closing(text, m.end() - 1), m.group(1)))

    def mod_at(pos):
        p = list(path)
        for s, e, name in inline:
            if s < pos < e:
                p.append(name)
        return p

    found = []
    for m in re.finditer(r"(?<![\w$])(crate|super)((?:\s*::\s*super)*)\s*::\s*", text):
        line = text.count("\n", 0, m.start()) + 1
        rest = text[m.end():]
        if rest.startswith("{"):
            end = closing(rest, 0)
            heads = group_heads(rest[1:end])
        else:
            im = IDENT.match(rest)
            heads = [im.group(0)] if im else []
        if m.group(1) == "crate":
            base = []
        else:
            ups = 1 + m.group(2).count("super")
            here = mod_at(m.start())
            if ups > len(here):
                continue
            base = here[: len(here) - ups]
        for h in heads:
            if h in ("self", "super", "crate"):
                continue
            full = base + [h]
            found.append((full[0], line))
    return found


def sccs(nodes, edges):
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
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
            out.append(sorted(comp))

    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return out


def cycle_path(comp, edges):
    """One concrete cycle through the first module of a component."""
    members = set(comp)
    start = comp[0]
    prev, queue = {start: None}, [start]
    while queue:
        v = queue.pop(0)
        for w in sorted(edges.get(v, ())):
            if w not in members:
                continue
            if w == start:
                path = [v]
                while prev[path[-1]] is not None:
                    path.append(prev[path[-1]])
                return list(reversed(path)) + [start]
            if w not in prev:
                prev[w] = v
                queue.append(w)
    return comp


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    ap.add_argument("--src", default=os.path.join(root, "src"))
    ap.add_argument("--guard", default=",".join(GUARDED))
    ap.add_argument("--why", action="store_true")
    args = ap.parse_args()
    guarded = [g for g in args.guard.split(",") if g]

    files = []
    for d, _, names in os.walk(args.src):
        for name in names:
            if name.endswith(".rs"):
                rel = os.path.relpath(os.path.join(d, name), args.src).replace(os.sep, "/")
                if rel not in ("lib.rs", "main.rs"):
                    files.append(rel)
    if not files:
        print(f"module-graph: no .rs files under {args.src}", file=sys.stderr)
        return 2
    modules = {module_path(f)[0] for f in files}

    edges, why = {}, {}
    for rel in sorted(files):
        with open(os.path.join(args.src, rel), encoding="utf-8") as fh:
            text = strip(fh.read())
        path = module_path(rel)
        src = path[0]
        for target, line in references(text, path):
            if target == src or target not in modules:
                continue
            edges.setdefault(src, set()).add(target)
            why.setdefault((src, target), f"src/{rel}:{line}")

    width = max(len(m) for m in modules)
    print("module dependencies (top-level modules of src/; * = guarded):")
    for m in sorted(modules):
        mark = "*" if m in guarded else " "
        deps = ", ".join(sorted(edges.get(m, ()))) or "-"
        print(f" {mark}{m:<{width}} -> {deps}")
        if args.why:
            for t in sorted(edges.get(m, ())):
                print(f"   {'':<{width}}    {t}: {why[(m, t)]}")

    bad = 0
    for comp in sccs(modules, edges):
        if len(comp) < 2:
            continue
        path = cycle_path(comp, edges)
        steps = " -> ".join(path)
        links = "; ".join(f"{a}->{b} at {why[(a, b)]}" for a, b in zip(path, path[1:]))
        inside = [f"{a}->{b} ({why[(a, b)]})" for a in comp
                  for b in sorted(edges.get(a, ())) if b in comp]
        if any(m in guarded for m in comp):
            bad += 1
            print(f"CYCLE among {{{', '.join(comp)}}}: {steps} ({links})")
        else:
            print(f"warning: cycle among {{{', '.join(comp)}}}: {steps} ({links})")
        print("  edges inside it: " + ", ".join(inside))
    if bad:
        print(f"module-graph: {bad} cycle(s) through guarded modules; break them "
              "(move the shared type into a module below both)")
        return 1
    print("module-graph: no cycle through " + ", ".join(guarded))
    return 0


if __name__ == "__main__":
    sys.exit(main())
