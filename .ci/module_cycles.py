#!/usr/bin/env python3
"""Module import graph of every crate target in a Cargo workspace, and its cycles.

Usage: cycles.py WORKSPACE_DIR [--edges]

For each crate target root (src/lib.rs, src/main.rs, src/bin/*, tests/*, benches/*) the
module tree is found by following `mod NAME;` declarations (with `#[path]`). An edge A -> B
is recorded when a file of module A names an item of module B through a path that starts
with `crate::`, `super::`, `self::` or the name of one of A's child modules (a uniform
path), in a `use` declaration or inline in code (comments
and string literals are skipped). Inline modules (`mod tests { ... }`) belong to the file
that holds them. A `pub use` (any visibility) of a module's own descendant is a
re-export, i.e. the module's facade, not a dependency, and is not an edge; everything else
is, including `use` in test modules. Cycles are the strongly connected components of more
than one module. Exit status 1 when any target has a cycle.
"""

import os
import re
import sys
from collections import defaultdict


def strip_code(text):
    """Replaces comments and string/char literals with spaces (keeps newlines)."""
    out = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i)
            j = n if j < 0 else j
            out.append(" " * (j - i))
            i = j
        elif text.startswith("/*", i):
            depth, j = 1, i + 2
            while j < n and depth:
                if text.startswith("/*", j):
                    depth, j = depth + 1, j + 2
                elif text.startswith("*/", j):
                    depth, j = depth - 1, j + 2
                else:
                    j += 1
            out.append(re.sub(r"[^\n]", " ", text[i:j]))
            i = j
        elif c == "r" and re.match(r'r#*"', text[i:i + 10]) and not (
            i > 0 and (text[i - 1].isalnum() or text[i - 1] == "_")
        ):
            m = re.match(r'r(#*)"', text[i:])
            end = '"' + m.group(1)
            j = text.find(end, i + len(m.group(0)))
            j = n if j < 0 else j + len(end)
            out.append(re.sub(r"[^\n]", " ", text[i:j]))
            i = j
        elif c == '"':
            j = i + 1
            while j < n and text[j] != '"':
                j += 2 if text[j] == "\\" else 1
            j += 1
            out.append(re.sub(r"[^\n]", " ", text[i:j]))
            i = j
        elif c == "'" and (
            (i + 2 < n and text[i + 2] == "'") or (i + 1 < n and text[i + 1] == "\\")
        ):
            j = text.find("'", i + 2 if text[i + 1] != "\\" else i + 3)
            j = n if j < 0 else j + 1
            out.append(" " * (j - i))
            i = j
        else:
            out.append(c)
            i += 1
    return "".join(out)


def expand_use_tree(tree):
    """`a::{b, c::{d, self}, e as f}` -> ['a::b', 'a::c::d', 'a::c', 'a::e']."""
    tree = re.sub(r"\s+", "", tree)
    results = []

    def split_top(s):
        parts, depth, cur = [], 0, ""
        for ch in s:
            if ch == "{":
                depth += 1
            elif ch == "}":
                depth -= 1
            if ch == "," and depth == 0:
                parts.append(cur)
                cur = ""
            else:
                cur += ch
        if cur:
            parts.append(cur)
        return parts

    def walk(prefix, s):
        if "{" in s and s.endswith("}"):
            k = s.index("{")
            head = s[:k].rstrip(":")
            inner = s[k + 1:-1]
            base = prefix + ([head] if head else [])
            for part in split_top(inner):
                walk(base, part)
        else:
            s = re.sub(r"as\w+$", "", s) if "as" in s and re.search(r"\w+as\w+$", s) else s
            segs = [x for x in s.split("::") if x]
            if segs and segs[-1] == "self":
                segs = segs[:-1]
            if segs and segs[-1] == "*":
                segs = segs[:-1]
            results.append("::".join(prefix + segs))

    walk([], tree)
    return results


def fix_as(tree):
    # ` as ` renames survive whitespace removal as `xasy`; drop them before expansion.
    return re.sub(r"\s+as\s+\w+", "", tree)


MOD_DECL = re.compile(
    r'(?:#\[path\s*=\s*"([^"]+)"\]\s*)?(?:#\[[^\]]*\]\s*)*(?:pub(?:\([^)]*\))?\s+)?mod\s+(\w+)\s*;'
)


def discover(root_file):
    """Returns {module_path: file} for the tree under one crate target root."""
    mods = {}

    def visit(path, file, mod_rs):
        mods[path] = file
        raw = open(file, encoding="utf-8").read()
        # path attributes live in attributes, which strip_code keeps; literals are needed.
        code = strip_code(raw)
        d = os.path.dirname(file)
        if not mod_rs:
            d = os.path.join(d, os.path.splitext(os.path.basename(file))[0])
        for m in re.finditer(r"(?:pub(?:\([^)]*\))?\s+)?mod\s+(\w+)\s*;", code):
            name = m.group(1)
            # Look for a #[path] attribute right before the declaration in the raw text.
            before = raw[max(0, m.start() - 200):m.start()]
            pm = re.search(r'#\[path\s*=\s*"([^"]+)"\]\s*(?:#\[[^\]]*\]\s*)*$', before)
            if pm:
                child = os.path.join(os.path.dirname(file), pm.group(1))
                visit(path + "::" + name, child, os.path.basename(child) == "mod.rs")
                continue
            a = os.path.join(d, name + ".rs")
            b = os.path.join(d, name, "mod.rs")
            if os.path.exists(a):
                visit(path + "::" + name, a, False)
            elif os.path.exists(b):
                visit(path + "::" + name, b, True)

    visit("crate", root_file, True)
    return mods


def resolve(path, here_full, mods):
    """Absolute module of a `crate::`/`super::`/`self::` path, collapsed to a known file module."""
    segs = path.split("::")
    if segs[0] == "crate":
        cur = ["crate"]
        segs = segs[1:]
    elif segs[0] in ("super", "self"):
        cur = here_full.split("::")
        while segs and segs[0] in ("super", "self"):
            if segs[0] == "super":
                cur = cur[:-1]
            segs = segs[1:]
    else:
        return None
    full = cur + segs
    for k in range(len(full), 0, -1):
        cand = "::".join(full[:k])
        if cand in mods:
            return cand
    return None


def edges_of(mod, file, mods):
    """Edges (target, kind) of one file module."""
    code = strip_code(open(file, encoding="utf-8").read())
    # Map each offset to the inline-module path it sits in.
    inline_at = []
    stack, depth = [], 0
    pending = None
    tokens = re.finditer(r"\bmod\s+(\w+)\s*\{|\{|\}", code)
    spans = []  # (start, end, inline path)
    opens = []
    for t in tokens:
        s = t.group(0)
        if s.startswith("mod"):
            opens.append((t.end(), t.group(1), True))
        elif s == "{":
            opens.append((t.end(), None, False))
        else:
            if opens:
                start, name, is_mod = opens.pop()
                if is_mod:
                    spans.append((start, t.start(), name))

    def full_path_at(off):
        names = [(s, n) for (s, e, n) in spans if s <= off <= e]
        names.sort()
        return "::".join([mod] + [n for _, n in names])

    children = {k.rsplit("::", 1)[1] for k in mods if k.startswith(mod + "::") and "::" not in k[len(mod) + 2:]}
    out = set()
    use_spans = []
    for m in re.finditer(r"(\bpub(?:\s*\([^)]*\))?\s+)?\buse\s+([^;]+);", code):
        use_spans.append((m.start(), m.end()))
        is_pub = m.group(1) is not None
        here = full_path_at(m.start())
        for p in expand_use_tree(fix_as(m.group(2))):
            if p.split("::")[0] in children and here == mod:
                p = "self::" + p  # a uniform path naming a child module
            if not re.match(r"(crate|super|self)(::|$)", p):
                continue
            tgt = resolve(p, here, mods)
            if tgt is None or tgt == mod:
                continue
            if is_pub and tgt.startswith(mod + "::"):
                continue  # a re-export of a descendant: the facade, not a dependency
            out.add((tgt, "use"))
    if children:
        names = "|".join(sorted(children))
        for m in re.finditer(r"(?<![\w:])(" + names + r")((?:::\w+)+)", code):
            if any(s <= m.start() < e for s, e in use_spans):
                continue
            if full_path_at(m.start()) != mod:
                continue
            tgt = resolve("self::" + m.group(1) + m.group(2), mod, mods)
            if tgt is not None and tgt != mod:
                out.add((tgt, "path"))
    for m in re.finditer(r"(?<![\w:])(crate|super|self)((?:::\w+)+)", code):
        if any(s <= m.start() < e for s, e in use_spans):
            continue
        here = full_path_at(m.start())
        tgt = resolve(m.group(1) + m.group(2), here, mods)
        if tgt is None or tgt == mod:
            continue
        out.add((tgt, "path"))
    return out


def sccs(nodes, adj):
    index, low, on, st, res = {}, {}, set(), [], []
    counter = [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        st.append(v)
        on.add(v)
        for w in adj[v]:
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = st.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            res.append(comp)

    sys.setrecursionlimit(10000)
    for v in nodes:
        if v not in index:
            strong(v)
    return res


def targets(crate_dir):
    roots = []
    for rel in ("src/lib.rs", "src/main.rs"):
        if os.path.exists(os.path.join(crate_dir, rel)):
            roots.append(rel)
    for sub in ("src/bin", "tests", "benches"):
        d = os.path.join(crate_dir, sub)
        if not os.path.isdir(d):
            continue
        for e in sorted(os.listdir(d)):
            p = os.path.join(d, e)
            if e.endswith(".rs") and os.path.isfile(p):
                roots.append(os.path.join(sub, e))
            elif os.path.isfile(os.path.join(p, "main.rs")):
                roots.append(os.path.join(sub, e, "main.rs"))
    return roots


def main():
    ws = sys.argv[1]
    show_edges = "--edges" in sys.argv
    crate_dirs = sorted(
        os.path.join(ws, "crates", c) for c in os.listdir(os.path.join(ws, "crates"))
    )
    if os.path.isfile(os.path.join(ws, "tests", "Cargo.toml")):
        crate_dirs.append(os.path.join(ws, "tests"))
    total_cycles = 0
    for cd in crate_dirs:
        if not os.path.isfile(os.path.join(cd, "Cargo.toml")):
            continue
        for root in targets(cd):
            mods = discover(os.path.join(cd, root))
            adj = defaultdict(set)
            nedges = 0
            lines = []
            for mod, file in sorted(mods.items()):
                for tgt, kind in sorted(edges_of(mod, file, mods)):
                    if tgt not in adj[mod]:
                        nedges += 1
                    adj[mod].add(tgt)
                    lines.append(f"    {mod} -> {tgt} ({kind})")
            comps = [sorted(c) for c in sccs(sorted(mods), adj) if len(c) > 1]
            name = os.path.relpath(os.path.join(cd, root), ws)
            status = "OK, a DAG" if not comps else f"{len(comps)} CYCLE(S)"
            print(f"{name}: {len(mods)} modules, {nedges} edges: {status}")
            if show_edges:
                # Keep one line per distinct (source, target) pair.
                seen = set()
                for ln in lines:
                    key = ln.rsplit(" (", 1)[0]
                    if key not in seen:
                        seen.add(key)
                        print(ln.rsplit(" (", 1)[0])
            for c in comps:
                total_cycles += 1
                print("  cycle: " + " <-> ".join(c))
                for a in c:
                    for b in sorted(adj[a]):
                        if b in c:
                            print(f"    {a} -> {b}")
    print(f"total: {total_cycles} cycle(s)")
    sys.exit(1 if total_cycles else 0)


if __name__ == "__main__":
    main()
