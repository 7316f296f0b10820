#!/usr/bin/env python3
"""The layering rules of ARCHITECTURE.md, checked (scripts/test runs this):

1. every dependency between workspace crates (normal, build and dev) is one the layer table
   below allows, so arrows point down only and there is no cycle;
2. no two source files of one crate import each other (a `use` or a `crate::`/`super::`
   path in code, comments ignored; re-exports are followed to the file that defines the
   item);
3. each controller setting is defined once: the names given with --once appear in at most
   three non-test source files (test modules at the end of a file and `tests/` folders do
   not count).

Prints what it checked; exits 1 on the first kind of violation found (all of them listed).
"""

import json
import os
import re
import subprocess
import sys

# What each crate may depend on (directly, any kind of dependency). The arrows of
# ARCHITECTURE.md, as data.
ALLOWED = {
    "echolock-core": set(),
    "echolock-physics": set(),
    "echolock-protocol": set(),
    "echolock-plot": set(),
    "echolock-testdata": set(),
    "echolock-board": {"echolock-core", "echolock-protocol", "echolock-testdata"},
    "echolock-sim": {"echolock-core", "echolock-physics"},
    "echolock-analysis": {"echolock-physics"},
    "echolock-facility": {"echolock-analysis", "echolock-physics", "echolock-testdata"},
    "echolock-runs": {"echolock-sim", "echolock-analysis", "echolock-core", "echolock-physics"},
    "echolock-cli": {
        "echolock-runs", "echolock-facility", "echolock-board", "echolock-plot",
        "echolock-core", "echolock-physics", "echolock-analysis", "echolock-sim",
        "echolock-protocol", "echolock-testdata",
    },
    "echolock-py": {
        "echolock-cli", "echolock-runs", "echolock-facility", "echolock-analysis",
    },
    "echolock-bench": {
        "echolock-runs", "echolock-facility", "echolock-core", "echolock-physics",
        "echolock-analysis", "echolock-sim", "echolock-testdata",
    },
}

ONCE_DEFAULT = ["tracking_bandwidth_hz", "amplitude_correction"]


def metadata(root):
    out = subprocess.run(
        ["cargo", "metadata", "--format-version", "1", "--no-deps"],
        cwd=root, check=True, capture_output=True, text=True,
    ).stdout
    return json.loads(out)


def check_dependencies(meta):
    problems = []
    names = {p["name"] for p in meta["packages"]}
    graph = {}
    for p in meta["packages"]:
        deps = {d["name"] for d in p["dependencies"] if d["name"] in names}
        graph[p["name"]] = deps
        if p["name"] not in ALLOWED:
            problems.append(f"{p['name']}: not in the layer table of tools/check-layers.py")
            continue
        for d in sorted(deps - ALLOWED[p["name"]]):
            problems.append(f"{p['name']} depends on {d}, which its layer does not allow")
    # A cycle (dev-dependencies included), whatever the table says.
    state = {}

    def visit(n, stack):
        state[n] = 1
        for d in graph.get(n, ()):
            if state.get(d) == 1:
                problems.append("dependency cycle: " + " -> ".join(stack + [n, d]))
            elif d not in state:
                visit(d, stack + [n])
        state[n] = 2

    for n in graph:
        if n not in state:
            visit(n, [])
    if "echolock-analysis" in graph.get("echolock-sim", set()):
        problems.append("echolock-sim depends on echolock-analysis")
    return graph, problems


def strip_comments(text):
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    lines = []
    for line in text.splitlines():
        # Drop `//` comments (doc comments included), but not inside string literals.
        out, in_str, i = [], False, 0
        while i < len(line):
            c = line[i]
            if c == '"' and (i == 0 or line[i - 1] != "\\"):
                in_str = not in_str
            if not in_str and line.startswith("//", i):
                break
            out.append(c)
            i += 1
        lines.append("".join(out))
    return "\n".join(lines)


def module_files(src):
    """Module path (tuple) -> file, for a crate's src folder."""
    mods = {}
    for dirpath, _, files in os.walk(src):
        for f in files:
            if not f.endswith(".rs"):
                continue
            path = os.path.join(dirpath, f)
            rel = os.path.relpath(path, src)[:-3].split(os.sep)
            if rel in (["lib"], ["main"]):
                key = ()
            elif rel[-1] == "mod":
                key = tuple(rel[:-1])
            else:
                key = tuple(rel)
            if rel[0] == "bin":
                continue
            mods[key] = path
    return mods


def reexports(text):
    """Items a file re-exports: name -> module path (relative, as written)."""
    out = {}
    for m in re.finditer(r"pub use\s+([^;]+);", text):
        spec = m.group(1).replace("\n", " ")
        if "{" in spec:
            base, inner = spec.split("{", 1)
            base = base.strip().rstrip(":")
            for item in inner.rstrip("}").split(","):
                item = item.strip()
                if not item:
                    continue
                name = item.split(" as ")[-1].strip().split("::")[-1]
                out[name] = base.split("::") + item.split(" as ")[0].strip().split("::")[:-1]
        else:
            parts = spec.strip().split(" as ")[0].split("::")
            out[parts[-1]] = parts[:-1]
    return out


def check_imports(crate_dir):
    src = os.path.join(crate_dir, "src")
    if not os.path.isdir(src):
        return []
    mods = module_files(src)
    texts = {k: strip_comments(open(p, encoding="utf-8").read()) for k, p in mods.items()}
    exported = {k: reexports(t) for k, t in texts.items()}

    def resolve(here, parts):
        """The module file a path names, following re-exports of items."""
        if not parts:
            return None
        if parts[0] == "crate":
            base, rest = (), parts[1:]
        elif parts[0] in ("super", "self"):
            # Relative to the module (not the file): `super` is the parent module.
            base, rest = here, parts
            while rest and rest[0] in ("super", "self"):
                if rest[0] == "super":
                    base = base[:-1]
                rest = rest[1:]
        else:
            return None
        target = base
        for p in rest:
            if target + (p,) in mods:
                target = target + (p,)
            else:
                # An item of `target`: follow a re-export of it, once.
                ex = exported.get(target, {}).get(p)
                if ex:
                    head = ex if ex[0] in ("crate", "super", "self") else ["self"] + ex
                    sub = resolve(target, head)
                    if sub is not None:
                        return sub
                break
        return target

    edges = {}
    for here, text in texts.items():
        test_at = text.find("#[cfg(test)]")
        code = text if test_at < 0 else text[:test_at]
        targets = set()
        paths = []
        for m in re.finditer(r"\buse\s+([^;]+);", code):
            spec = re.sub(r"\s+", "", m.group(1))
            if spec.startswith("pub"):
                spec = spec[3:]
            paths.extend(expand_use(spec))
        for m in re.finditer(r"\b((?:crate|super)(?:::[A-Za-z_][A-Za-z0-9_]*)+)", code):
            paths.append(m.group(1).split("::"))
        for parts in paths:
            t = resolve(here, parts)
            if t is not None and t != here:
                targets.add(t)
        edges[here] = targets
    problems = []
    seen = set()
    for a, ts in edges.items():
        for b in ts:
            if a in edges.get(b, set()) and (b, a) not in seen:
                seen.add((a, b))
                problems.append(
                    f"{os.path.relpath(mods[a])} and {os.path.relpath(mods[b])} import each other"
                )
    return problems


def expand_use(spec):
    """`a::{b, c::{d}}` -> [[a, b], [a, c, d]]."""
    if "{" not in spec:
        return [spec.split(" as ")[0].split("as")[0].split("::")] if spec else []
    i = spec.index("{")
    base = spec[:i].rstrip(":").split("::") if spec[:i] else []
    inner = spec[i + 1 : spec.rindex("}")]
    items, depth, cur = [], 0, ""
    for c in inner:
        if c == "," and depth == 0:
            items.append(cur)
            cur = ""
            continue
        depth += c == "{"
        depth -= c == "}"
        cur += c
    items.append(cur)
    out = []
    for it in items:
        if not it:
            continue
        for sub in expand_use(it):
            if sub == ["self"]:
                out.append(base)
            else:
                out.append(base + sub)
    return out


def non_test_files_with(root, name):
    hits = []
    for base in ["crates", "firmware", "bench"]:
        for dirpath, dirs, files in os.walk(os.path.join(root, base)):
            dirs[:] = [d for d in dirs if d not in ("target", "tests")]
            if os.sep + "src" not in dirpath + os.sep and not dirpath.endswith("src"):
                continue
            for f in files:
                if f.endswith(".rs"):
                    p = os.path.join(dirpath, f)
                    text = open(p, encoding="utf-8").read()
                    at = text.find("#[cfg(test)]")
                    code = text if at < 0 else text[:at]
                    if re.search(r"\b" + re.escape(name) + r"\b", code):
                        hits.append(os.path.relpath(p, root))
    return hits


def main():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    once = ONCE_DEFAULT
    if "--once" in sys.argv:
        once = sys.argv[sys.argv.index("--once") + 1 :]
    meta = metadata(root)
    graph, problems = check_dependencies(meta)
    print("crates and what they depend on (all kinds):")
    for n in sorted(graph):
        print(f"  {n}: {', '.join(sorted(graph[n])) or '-'}")
    for p in meta["packages"]:
        problems += check_imports(os.path.dirname(p["manifest_path"]))
    for name in once:
        hits = non_test_files_with(root, name)
        print(f"`{name}` in {len(hits)} non-test source files: {', '.join(hits)}")
        if len(hits) > 3:
            problems.append(f"`{name}` appears in {len(hits)} non-test source files (at most 3)")
    if problems:
        print("\nLAYERING PROBLEMS:")
        for p in problems:
            print("  " + p)
        sys.exit(1)
    print("layers: no cycle, arrows down only, no two files of a crate import each other")


if __name__ == "__main__":
    main()
