#!/usr/bin/env python3
"""The house rules that neither rustc nor clippy checks, run first by
scripts/test (seconds, before anything compiles):

1. Imports go one way. In every crate, within every module that has
   submodules (the crate root, `env`, `fused`, ...), the graph of which child
   names which sibling has no cycle. A child's whole subtree counts as the
   child; a name its parent re-exports (`pub use task::Env` in `env/mod.rs`)
   counts as the module that defines it; test-only modules count too.
2. Every dependency a manifest declares is used: its crate name appears in
   the sources of the targets that can use it ([dependencies]: `src/`,
   `build.rs`; [dev-dependencies]: also `tests/`, `benches/`, `examples/`).
   A dependency kept for its features alone is listed, with its reason, in
   `[package.metadata.cargo-machete] ignored` (cargo-machete's own key).
3. The Python crate's dependencies get the features the workspace's test
   build gives them (`cargo tree` for both), so `pip install ./python`
   after `cargo test --workspace --all-features` reuses what that compiled;
   a shared dependency whose features differ is named with the pin to add
   to python/Cargo.toml's feature pins (about 5 s: `cargo tree` runs).
4. The test profile's cold crates: `[profile.dev.package]` in Cargo.toml
   lists at opt-level 0 exactly the crates that only run while compiling
   (proc-macros, build scripts' helpers) and those linked only through
   the `remote` feature (zenoh's network stack); every other dependency
   stays at the `"*"` entry's opt-level 3 (the same trees, and one
   without the feature).
5. No source file over 700 lines and no function over 100 (a function runs
   from its `fn` line to the brace that closes it at the same indentation,
   as rustfmt lays it out; tests count too).

Exit 0 with one line per check, or 1 with every breach named.
"""

import functools
import pathlib
import re
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
MAX_LINES = 700
MAX_FN_LINES = 100
FN_START = re.compile(r"^(\s*)(?:pub(?:\([^)]*\))? )?(?:const )?(?:async )?(?:unsafe )?fn (\w+)")


def strip_comments(text):
    """Rust source without its comments and with every string literal
    emptied (a small lexer: line and nested block comments, strings, raw
    strings, byte strings, char literals told from lifetimes)."""
    out, i, n = [], 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            i = text.find("\n", i)
            i = n if i < 0 else i
        elif text.startswith("/*", i):
            depth, i = 1, i + 2
            while i < n and depth:
                if text.startswith("/*", i):
                    depth, i = depth + 1, i + 2
                elif text.startswith("*/", i):
                    depth, i = depth - 1, i + 2
                else:
                    i += 1
        elif c == "r" and re.match(r'r#*"', text[i:i + 8]) and not (i and (text[i - 1].isalnum() or text[i - 1] == "_")):
            hashes = re.match(r'r(#*)"', text[i:]).group(1)
            close = text.find('"' + hashes, i + len(hashes) + 2)
            out.append('""')
            i = n if close < 0 else close + 1 + len(hashes)
        elif c == '"':
            i += 1
            while i < n and text[i] != '"':
                i += 2 if text[i] == "\\" else 1
            out.append('""')
            i += 1
        elif c == "'" and re.match(r"'(\\.[^']*|[^\\'])'", text[i:i + 12]):
            m = re.match(r"'(\\.[^']*|[^\\'])'", text[i:])
            out.append("' '")
            i += m.end()
        else:
            out.append(c)
            i += 1
    return "".join(out)


def use_paths(text):
    """Every path the text names: `use` items with their braces expanded
    (one path per leaf) and inline `crate::a::b` / `super::a` paths."""
    paths = []
    for m in re.finditer(r"\buse\s+([^;]+);", text):
        paths.extend(expand(re.sub(r"\s+", "", m.group(1))))
    paths.extend(re.findall(r"\b(?:crate|super|self)(?:::\w+)+", text))
    return paths


def expand(tree):
    """`a::{b, c::{d}}` -> [a::b, a::c::d]."""
    brace = tree.find("{")
    if brace < 0:
        return [tree.split(" as ")[0]]
    prefix, inner = tree[:brace], tree[brace + 1 : tree.rfind("}")]
    parts, depth, cur = [], 0, ""
    for ch in inner:
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
            continue
        depth += ch == "{"
        depth -= ch == "}"
        cur += ch
    parts.append(cur)
    out = []
    for p in parts:
        if p:
            out.extend(prefix + q for q in expand(p))
    return out


class Crate:
    """A crate's module tree: module path (tuple) -> its files' text."""

    def __init__(self, src):
        self.src = src
        self.text = {}
        for f in sorted(src.rglob("*.rs")):
            rel = f.relative_to(src).with_suffix("").parts
            if rel[-1] == "mod" or (len(rel) == 1 and rel[0] in ("lib", "main")):
                rel = rel[:-1]
            self.text[rel] = strip_comments(f.read_text())
        self.reexports = {m: self.find_reexports(m) for m in self.text}

    def find_reexports(self, module):
        """Names `module` re-exports from its own children: name -> child."""
        out = {}
        for m in re.finditer(r"\bpub\s+use\s+([^;]+);", self.text[module]):
            for path in expand(re.sub(r"\s+", "", m.group(1))):
                segs = path.split("::")
                if segs[0] == "self":
                    segs = segs[1:]
                if len(segs) >= 2 and module + (segs[0],) in self.text:
                    out[segs[-1]] = segs[0]
        return out

    def resolve(self, module, path):
        """The module (tuple) a path written in `module` names, or None for
        a path outside the crate."""
        segs = path.split("::")
        if segs[0] == "crate":
            base, segs = (), segs[1:]
        elif segs[0] in ("super", "self"):
            base = module
            while segs and segs[0] in ("super", "self"):
                if segs[0] == "super":
                    base = base[:-1]
                segs = segs[1:]
        else:
            return None
        target = base
        for s in segs:
            if target + (s,) in self.text:
                target = target + (s,)
            elif s in self.reexports.get(target, {}):
                target = target + (self.reexports[target][s],)
            else:
                break
        return target

    def edges(self):
        """(from module, to module) for every path named."""
        for module, text in self.text.items():
            for path in use_paths(text):
                t = self.resolve(module, path)
                if t is not None and t != module:
                    yield module, t

    def cycles(self):
        """Cycles among siblings, each as a list of module names."""
        parents = {m[:-1] for m in self.text if m}
        graph = {p: {} for p in parents}
        for a, b in self.edges():
            # The deepest common ancestor whose children differ.
            k = 0
            while k < min(len(a), len(b)) and a[k] == b[k]:
                k += 1
            if k == len(a) or k == len(b):
                continue  # a module naming its own ancestor or descendant
            parent = a[:k]
            graph[parent].setdefault(a[k], set()).add(b[k])
        found = []
        for parent, g in graph.items():
            for cycle in find_cycles(g):
                found.append(["::".join(parent + (c,)) for c in cycle])
        return found


def find_cycles(g):
    """One cycle per strongly connected component of more than one node."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(g.get(v, ())):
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

    for v in sorted(set(g) | {w for ws in g.values() for w in ws}):
        if v not in index:
            visit(v)
    return out


def read_manifest(path):
    """The parts of a Cargo.toml this check reads, as nested dicts: tables
    and arrays of tables, keys with string, list-of-strings and inline-table
    values (enough for this workspace's manifests; Python 3.9 has no TOML
    reader)."""
    root, table = {}, None
    text = re.sub(r"#[^\n\"]*", "", path.read_text())
    # Join multi-line arrays.
    text = re.sub(r"\[\s*\n(.*?)\]", lambda m: "[" + m.group(1).replace("\n", " ") + "]", text, flags=re.S)
    for line in text.splitlines():
        line = line.strip()
        if not line:
            continue
        m = re.fullmatch(r"\[\[([\w.-]+)\]\]", line)
        if m:
            table = {}
            root.setdefault(m.group(1), []).append(table)
            continue
        m = re.fullmatch(r"\[([\w.\-\"*]+)\]", line)
        if m:
            table = root
            for part in m.group(1).split("."):
                table = table.setdefault(part.strip('"'), {})
            continue
        m = re.fullmatch(r"([\w\-.\"]+)\s*=\s*(.*)", line)
        if m and table is not None:
            key, value = m.group(1), m.group(2).strip()
            if value.startswith("["):
                value = re.findall(r'"([^"]*)"', value)
            elif value.startswith('"'):
                value = value.strip('"')
            elif value.startswith("{"):
                value = dict(re.findall(r'([\w-]+)\s*=\s*"([^"]*)"', value)) | {"table": True}
            key = key.split(".")[0]  # `serde.workspace = true`: the dependency serde
            table[key] = value
    return root


def members():
    ws = read_manifest(ROOT / "Cargo.toml")
    return [ROOT / m for m in ws["workspace"]["members"]]


def unused_dependencies(crate_dir):
    manifest = read_manifest(crate_dir / "Cargo.toml")
    ignored = set(
        manifest.get("package", {})
        .get("metadata", {})
        .get("cargo-machete", {})
        .get("ignored", [])
    )
    # Every target of the crate may use any of its dependencies.
    files = [f for f in sorted(crate_dir.rglob("*.rs")) if "target" not in f.parts]
    text = "".join(strip_comments(f.read_text()) for f in files)
    breaches = []
    for table in ("dependencies", "dev-dependencies", "build-dependencies"):
        for dep in manifest.get(table, {}):
            ident = dep.replace("-", "_")
            if dep in ignored:
                continue
            if not re.search(rf"\b{ident}(::|!|\s+as\b|\s*;)", text):
                breaches.append(f"{crate_dir.name}/Cargo.toml: [{table}] {dep} is never used")
    return breaches


@functools.cache
def cargo_tree(*args):
    """`cargo tree ARGS`' lines, each package as `name vX.Y.Z [features]`
    (run once per ARGS: rules 3 and 4 ask for the same trees)."""
    return subprocess.run(
        ["cargo", "tree", *args, "--prefix", "none", "-f", "{p} [{f}]"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.splitlines()


def resolved_features(*args):
    """`cargo tree`'s packages as {"name vX.Y.Z": set of feature sets}: a
    package built for the host and for the target may have two."""
    packages = {}
    for line in cargo_tree(*args):
        line = line.replace(" (*)", "").replace(" (proc-macro)", "")
        package, _, features = line.rpartition(" [")
        if not package or "(/" in package:  # a workspace member
            continue
        packages.setdefault(package, set()).add(features.rstrip("]"))
    return packages


def unpinned_features():
    """Shared dependencies the pip build of python/ would compile again."""
    # The linked dependencies alone (where a package is built once, for the
    # target), then with the proc-macros' and build scripts' (where a
    # package built for the host and for the target lists both sets).
    breaches = []
    for tests_edges, python_edges in (
        ("normal,dev,no-proc-macro", "normal,no-proc-macro"),
        ("normal,build,dev", "normal,build"),
    ):
        breaches += differing(
            resolved_features("--workspace", "--all-features", "-e", tests_edges),
            resolved_features("-p", "rfsr-python", "-e", python_edges),
        )
    return list(dict.fromkeys(breaches))


def differing(tests, python):
    breaches = []
    for package, feature_sets in sorted(python.items()):
        for features in sorted(feature_sets - tests.get(package, set())):
            want = " or ".join(f"[{f}]" for f in sorted(tests.get(package, ())))
            breaches.append(
                f"python/Cargo.toml: {package} gets [{features}] in the pip build "
                f"and {want} in the test build: pin the test build's features "
                "(the feature pins), or pip compiles it and its dependents again"
            )
    return breaches


def package_names(*args):
    """The dependency names `cargo tree` lists (workspace members left out)."""
    lines = cargo_tree(*args)
    return {line.split()[0] for line in lines if line.strip() and "(/" not in line}


def cold_profile():
    """Crates at the wrong opt-level in the test profile (rule 4)."""
    everything = package_names("--workspace", "--all-features", "-e", "normal,build,dev")
    linked = package_names("--workspace", "--all-features", "-e", "normal,dev,no-proc-macro")
    without_remote = package_names(
        *("-p", "learner", "-p", "rfsr-tests", "-p", "rfsr-python"),
        *("-e", "normal,dev,no-proc-macro"),
    )
    cold = {n: "only runs while compiling" for n in everything - linked}
    cold |= {n: "is linked only through the `remote` feature" for n in linked - without_remote}
    text = (ROOT / "Cargo.toml").read_text()
    section = text.split("[profile.dev.package]", 1)[1].split("\n[", 1)[0]
    listed = set(re.findall(r"^([\w-]+) = \{ opt-level = 0 \}", section, re.M))
    breaches = [
        f"Cargo.toml: [profile.dev.package] {n} {why}: add `{n} = {{ opt-level = 0 }}`"
        for n, why in sorted(cold.items())
        if n not in listed
    ]
    breaches += [
        f"Cargo.toml: [profile.dev.package] {n} is at opt-level 0 but linked into "
        "the tests without the `remote` feature, or no longer a dependency: remove it"
        for n in sorted(listed - cold.keys())
    ]
    return breaches


def long_functions(text):
    """(line, name, length) of each function over MAX_FN_LINES lines."""
    lines = text.split("\n")
    found = []
    for i, line in enumerate(lines):
        m = FN_START.match(line)
        if not m:
            continue
        indent = m.group(1)
        j = i
        while j < len(lines) and "{" not in lines[j] and not lines[j].rstrip().endswith(";"):
            j += 1
        if j == len(lines) or lines[j].rstrip().endswith(";"):
            continue  # a declaration without a body
        close = indent + "}"
        k = j + 1
        while k < len(lines) and lines[k].rstrip() != close:
            k += 1
        if k - i + 1 > MAX_FN_LINES:
            found.append((i + 1, m.group(2), k - i + 1))
    return found


def main():
    breaches = []
    crates = 0
    for m in members():
        for src in [m / "src", m] if m.name == "tests" else [m / "src"]:
            if src.is_dir() and any(src.glob("*.rs")):
                crates += 1
                for cycle in Crate(src).cycles():
                    rel = src.relative_to(ROOT)
                    breaches.append(f"{rel}: an import circle: {' <-> '.join(cycle)}")
        breaches += unused_dependencies(m)
    breaches += unpinned_features()
    breaches += cold_profile()
    for f in sorted(ROOT.glob("*/**/*.rs")):
        rel = f.relative_to(ROOT)
        if rel.parts[0] == "target":
            continue
        text = f.read_text()
        n = text.count("\n")
        if n > MAX_LINES:
            breaches.append(f"{rel}: {n} lines (at most {MAX_LINES}): split it by role")
        for line, name, length in long_functions(text):
            breaches.append(
                f"{rel}:{line}: fn {name} is {length} lines (at most {MAX_FN_LINES}): split it"
            )
    if breaches:
        print("house rules broken:", *breaches, sep="\n  ")
        return 1
    print(
        f"house: imports one way in {crates} crates, every dependency used, "
        "the Python build's features pinned, the cold crates at opt-level 0, "
        f"files <= {MAX_LINES} lines, functions <= {MAX_FN_LINES}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
