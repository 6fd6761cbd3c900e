#!/usr/bin/env python3
"""Measure the code layout of a Rust cargo workspace, to keep the layout honest.

Three habits rot quietly unless something counts them: modules that import each
other in circles (so nothing can be understood, moved or split on its own),
functions that grow to hundreds of lines, and a binary main.rs that slowly
becomes the program instead of a thin shell over the library.  This script
counts them, plus the public surface of each crate, with no dependencies.

Crates: the root package's src/ (when the root Cargo.toml has [package]) and
every crates/<name>/src/ (named from its Cargo.toml, else the dir).  Measures:

1. Import circles, per crate.  A file is a module (src/lib.rs and src/main.rs
   are the root `crate`; src/a.rs or src/a/mod.rs is `a`; src/a/b.rs is
   `a::b`; src/bin/ is left out).  File A -> module B when A names B through
   `crate::b...`, `super::...` or `self::...` (resolved from A's module); with
   --child-paths also through a bare `c::...` where c is A's own child module
   (`use client::X` in a mod.rs: valid Rust, and a real edge, but it turns
   every mod.rs whose children `use super::*` into a circle).
   Paths go to the deepest existing module they name
   (crate::a::b::Thing -> a::b if a/b.rs exists, else a); use-groups
   `crate::{a, b::{c}}` are expanded.  Edges to itself or into the crate root
   are ignored.  Strongly connected components with >= 2 files are reported.
2. Function lengths: every `fn` with a body, lines from the `fn` line to its
   closing brace.  Nested fns are measured separately (and also count inside
   their enclosing fn).  Closures are not fns.
3. Lines of each binary entry: src/main.rs, src/bin/*.rs, [[bin]] paths, for
   the root package and each crate.
4. Top-level `pub` and `pub(crate)` items (column 0) per crate.

Everything skips comments, string/char literals (raw strings included) and
`#[cfg(test)] mod ... { }` blocks (or files declared by `#[cfg(test)] mod x;`).
Tests/, benches/ and examples/ lie outside src/ and are never read.  It is a
text scan, not a parser: #[path] attributes, macros that generate modules and
inline `mod x { }` blocks (their `super::` resolves as if in the file) are not
modelled.

Usage: layout_check.py [ROOT] [--json] [--top N] [--child-paths]
                       [--max-fn-lines N] [--max-main-lines N] [--max-circles N]
With any --max-* given, exits 1 naming every limit exceeded (a CI ratchet).
"""
import argparse
import bisect
import json
import re
import sys
from pathlib import Path

# Functions allowed past --max-fn-lines because they are tables with one line
# per entry (e.g. a range table), not logic.  Entries are
# (file path suffix, fn name), e.g. the config range table.
# Exempt functions are still listed (marked) but not counted or limited.
FN_EXEMPT: list[tuple[str, str]] = [("crates/config/src/ranges.rs", "table")]

LONG_FN = 150
RAW_STR = re.compile(r'[bc]?r(#*)"')
CHAR_LIT = re.compile(r"'(?:\\(?:u\{[0-9a-fA-F]+\}|x[0-9a-fA-F]{2}|.)|[^\\'\n])'")
CFG_TEST_MOD = re.compile(
    r'#\[cfg\(test\)\]\s*(?:#\[[^\]]*\]\s*)*(?:pub(?:\([^)]*\))?\s+)?mod\s+(\w+)\s*([{;])')
PATH_START = re.compile(r'(?<![\w$:])(crate|super|self|[a-z_]\w*)\s*::')  # not $crate
IDENT = re.compile(r'\s*(?:r#)?([A-Za-z_]\w*|\*)\s*')
AS_RENAME = re.compile(r'\s*as\s+\w+')
FN_ITEM = re.compile(r'\bfn\s+(?:r#)?(\w+)')
IMPL_OR_TRAIT = re.compile(
    r'(?m)^[ \t]*(?:pub(?:\([^)]*\))?\s+)?(?:unsafe\s+)?(?:impl\b|trait\s+(\w+))')
ITEM_KINDS = r'(?:(?:async|const|unsafe|extern\s*(?:"[^"]*")?)\s+)*' \
             r'(?:fn|struct|enum|const|static|type|trait|mod|use|union)\b'
PUB_ITEM = re.compile(r'(?m)^pub\s+' + ITEM_KINDS)
PUB_CRATE_ITEM = re.compile(r'(?m)^pub\(crate\)\s+' + ITEM_KINDS)


def blank(s):
    """Spaces for every character but newlines, so line numbers survive."""
    return re.sub(r'[^\n]', ' ', s)


def strip_code(text):
    """Blank comments and string/char literals (keeping a pair of quotes)."""
    out, i, n = [], 0, len(text)
    while i < n:
        c, j = text[i], None
        if text.startswith('//', i):
            j = text.find('\n', i)
            j = n if j < 0 else j
        elif text.startswith('/*', i):
            depth, j = 0, i
            while j < n:
                if text.startswith('/*', j):
                    depth, j = depth + 1, j + 2
                elif text.startswith('*/', j):
                    depth, j = depth - 1, j + 2
                    if depth == 0:
                        break
                else:
                    j += 1
        elif (m := RAW_STR.match(text, i)) and not re.match(r'\w', text[i - 1:i]):
            end = text.find('"' + m.group(1), m.end())
            j = n if end < 0 else end + 1 + len(m.group(1))
            out.append('""' + blank(text[i + 2:j]))
            i = j
            continue
        elif c == '"':
            j = i + 1
            while j < n and text[j] != '"':
                j += 2 if text[j] == '\\' else 1
            out.append('""' + blank(text[i + 2:j + 1]))
            i = j + 1
            continue
        elif c == "'" and (m := CHAR_LIT.match(text, i)):
            j = m.end()
        if j is None:
            out.append(c)
            i += 1
        else:
            out.append(blank(text[i:j]))
            i = j
    return ''.join(out)


def match_brace(s, i):
    """Index of the '}' closing the '{' at s[i] (len(s) if unbalanced)."""
    depth = 0
    for j in range(i, len(s)):
        if s[j] == '{':
            depth += 1
        elif s[j] == '}':
            depth -= 1
            if depth == 0:
                return j
    return len(s)


def strip_tests(s):
    """Blank `#[cfg(test)] mod x { }` blocks; return (code, names of `mod x;`)."""
    test_children = set()
    for m in reversed(list(CFG_TEST_MOD.finditer(s))):
        if m.group(2) == ';':
            test_children.add(m.group(1))
        else:
            end = match_brace(s, m.end() - 1)
            s = s[:m.start()] + blank(s[m.start():end + 1]) + s[end + 1:]
    return s, test_children


def package_info(manifest):
    """(package name or None, [[bin]] paths) from a Cargo.toml, by regex."""
    text = manifest.read_text() if manifest.exists() else ''
    pkg = re.search(r'(?ms)^\[package\]\s*$(.*?)(?=^\[|\Z)', text)
    name = pkg and re.search(r'(?m)^name\s*=\s*"([^"]+)"', pkg.group(1))
    bins = re.findall(r'(?ms)^\[\[bin\]\]\s*$(?:(?!^\[).)*?^path\s*=\s*"([^"]+)"', text)
    return (name.group(1) if name else None), (bins if pkg else [])


def discover_crates(root):
    """The root package (if [package] and src/ exist) and every crates/*/src/.

    A crate dir without a Cargo.toml yet (mid-move) is named after the dir."""
    name, bins = package_info(root / 'Cargo.toml')
    crates = [{'name': name, 'dir': root, 'bins': bins}] if name and (root / 'src').is_dir() else []
    for d in sorted(p.parent for p in root.glob('crates/*/src') if p.is_dir()):
        name, bins = package_info(d / 'Cargo.toml')
        crates.append({'name': name or d.name, 'dir': d, 'bins': bins})
    return crates


def module_of(rel):
    """Module path tuple for a file path relative to src/ (None for src/bin)."""
    parts = rel.with_suffix('').parts
    if parts[0] == 'bin':
        return None
    if parts in (('lib',), ('main',)):
        return ()
    return parts[:-1] if parts[-1] == 'mod' else parts


def skip_ws(s, i):
    while i < len(s) and s[i].isspace():
        i += 1
    return i


def parse_tree(s, i):
    """Parse a path or use-tree at s[i:]; return (list of segment lists, end)."""
    segs = []
    while (m := IDENT.match(s, i)):
        segs.append(m.group(1))
        i = m.end()
        if not s.startswith('::', i):
            break
        i = skip_ws(s, i + 2)
        if s.startswith('{', i):  # a use-group: expand each branch
            paths, i = [], i + 1
            while True:
                sub, j = parse_tree(s, i)
                paths += [segs + p for p in sub if p]
                j = skip_ws(s, (m := AS_RENAME.match(s, j)) and m.end() or j)
                if s.startswith(',', j):
                    i = j + 1
                    continue
                i = j + 1 if s.startswith('}', j) else j
                break
            return paths or [segs], i
    return [segs], i  # `::<` (turbofish) or a non-path ends it


def resolve(path, here, modules, child_paths):
    """Deepest existing module named by a path seen in module `here`."""
    head, k = path[0], 0
    if head == 'crate':
        base, k = (), 1
    elif head in ('super', 'self'):
        base = here
        while k < len(path) and path[k] in ('super', 'self'):
            if path[k] == 'super':
                if not base:
                    return None
                base = base[:-1]
            k += 1
    elif child_paths and here + (head,) in modules:
        base, k = here + (head,), 1
    else:
        return None
    for seg in path[k:]:
        if base + (seg,) not in modules:
            break
        base += (seg,)
    return base


def tarjan(graph):
    index, low, stack, on, sccs = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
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
            sccs.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sccs


def functions(s):
    """[(line, qualified name, length)] for every fn with a body in code s."""
    starts = [0] + [m.end() for m in re.finditer('\n', s)]
    blocks = []  # (start, end, type name) of impl and trait blocks
    for m in IMPL_OR_TRAIT.finditer(s):
        brace = s.find('{', m.end())
        if brace < 0 or ';' in s[m.end():brace]:
            continue
        name = m.group(1)
        if not name:
            head = re.sub(r'^\s*<[^{]*?>(?=\s*[\w:(&])', '', s[m.end():brace], count=1)
            head = re.split(r'\bwhere\b', head)[0]
            head = re.split(r'\bfor\s+(?!<)', head)[-1]
            idents = re.findall(r'[A-Za-z_]\w*', re.sub(r'<.*', '', head, flags=re.S))
            name = idents[-1] if idents else '?'
        blocks.append((brace, match_brace(s, brace), name))
    out = []
    for m in FN_ITEM.finditer(s):
        depth, j = 0, m.end()
        while j < len(s) and not (depth == 0 and s[j] in '{;'):
            depth += (s[j] in '([') - (s[j] in ')]')
            j += 1
        if j >= len(s) or s[j] == ';':
            continue
        owner = [b[2] for b in blocks if b[0] < m.start() < b[1]]
        name = (owner[-1] + '::' if owner else '') + m.group(1)
        first, last = (bisect.bisect_right(starts, k) for k in (m.start(), match_brace(s, j)))
        out.append((first, name, last - first + 1))
    return out


def import_graph(files, child_paths):
    """{file: files it imports}; files maps path -> (module, code, _)."""
    by_mod = {f[0]: p for p, f in files.items() if f[0]}  # the root () is no target
    graph = {}
    for path, (mod, code, _) in files.items():
        if mod is None:
            continue
        targets, pos = set(), 0
        while (m := PATH_START.search(code, pos)):
            paths, pos = parse_tree(code, m.start())
            pos = max(pos, m.end())
            for p in paths:
                t = resolve(p, mod, by_mod, child_paths)
                if t and t != mod:
                    targets.add(by_mod[t])
        graph[path] = targets
    return graph


def measure(root, child_paths=False):
    crates, circles, fns, mains = [], [], [], []
    for crate in discover_crates(root):
        src, files = crate['dir'] / 'src', {}
        for path in sorted(src.rglob('*.rs')):
            code, test_children = strip_tests(strip_code(path.read_text(errors='replace')))
            files[path] = (module_of(path.relative_to(src)), code, test_children)
        test_mods = {mod + (c,) for mod, _, tc in files.values() if mod is not None for c in tc}
        files = {p: f for p, f in files.items()
                 if f[0] is None or not any(f[0][:len(t)] == t for t in test_mods)}
        for comp in tarjan(import_graph(files, child_paths)):
            if len(comp) >= 2:
                circles.append({'crate': crate['name'],
                                'files': [str(p.relative_to(root)) for p in comp]})
        pub = pub_crate = 0
        for path, (_, code, _) in files.items():
            rel = str(path.relative_to(root))
            pub += len(PUB_ITEM.findall(code))
            pub_crate += len(PUB_CRATE_ITEM.findall(code))
            for line, name, length in functions(code):
                exempt = any(rel.endswith(suf) and name.split('::')[-1] == fn for suf, fn in FN_EXEMPT)
                fns.append({'file': rel, 'line': line, 'name': name, 'lines': length, 'exempt': exempt})
        crates.append({'name': crate['name'], 'files': len(files), 'pub': pub, 'pub_crate': pub_crate})
        entries = [src / 'main.rs', *sorted((src / 'bin').glob('*.rs')),
                   *(crate['dir'] / b for b in crate['bins'])]
        for p in dict.fromkeys(e.resolve() for e in entries if e.exists()):
            mains.append({'file': str(p.relative_to(root.resolve())),
                          'lines': len(p.read_text(errors='replace').splitlines())})
    fns.sort(key=lambda f: (-f['lines'], f['file'], f['line']))
    return {'crates': crates, 'circles': circles, 'functions': fns, 'mains': mains}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('root', nargs='?', type=Path, default=Path(__file__).resolve().parent.parent)
    ap.add_argument('--json', action='store_true', help='machine-readable output')
    ap.add_argument('--top', type=int, default=15, help='longest functions to list')
    ap.add_argument('--child-paths', action='store_true',
                    help='count bare paths into child modules as import edges')
    ap.add_argument('--max-fn-lines', type=int)
    ap.add_argument('--max-main-lines', type=int)
    ap.add_argument('--max-circles', type=int)
    args = ap.parse_args()
    r = measure(args.root.resolve(), args.child_paths)
    counted = [f for f in r['functions'] if not f['exempt']]
    failures = []
    if args.max_circles is not None and len(r['circles']) > args.max_circles:
        failures.append(f"{len(r['circles'])} import circles > --max-circles {args.max_circles}")
    if args.max_fn_lines is not None:
        over = [f for f in counted if f['lines'] > args.max_fn_lines]
        failures += [f"fn {f['name']} at {f['file']}:{f['line']} has {f['lines']} lines "
                     f"> --max-fn-lines {args.max_fn_lines}" for f in over]
    if args.max_main_lines is not None:
        failures += [f"{m['file']} has {m['lines']} lines > --max-main-lines {args.max_main_lines}"
                     for m in r['mains'] if m['lines'] > args.max_main_lines]
    summary = {'circles': len(r['circles']), 'functions': len(r['functions']),
               f'functions_over_{LONG_FN}': sum(f['lines'] > LONG_FN for f in counted),
               'pub': sum(c['pub'] for c in r['crates']),
               'pub_crate': sum(c['pub_crate'] for c in r['crates'])}
    if args.json:
        print(json.dumps({**r, 'functions': r['functions'][:args.top], 'summary': summary,
                          'failures': failures}, indent=2))
    else:
        print(f"Import circles: {summary['circles']}")
        for c in r['circles']:
            print(f"  [{c['crate']}] {len(c['files'])} files: " + ', '.join(c['files']))
        print(f"\nLongest functions (of {summary['functions']}; "
              f"{summary[f'functions_over_{LONG_FN}']} over {LONG_FN} lines, exempt ones not counted):")
        for f in r['functions'][:args.top]:
            mark = '  (exempt)' if f['exempt'] else ''
            print(f"  {f['lines']:5}  {f['file']}:{f['line']}  {f['name']}{mark}")
        print('\nBinary entry points:')
        for m in r['mains']:
            print(f"  {m['lines']:5}  {m['file']}")
        print('\nTop-level items:      pub  pub(crate)  files')
        for c in r['crates'] + [{'name': 'TOTAL', 'files': sum(c['files'] for c in r['crates']),
                                 'pub': summary['pub'], 'pub_crate': summary['pub_crate']}]:
            print(f"  {c['name']:18} {c['pub']:5} {c['pub_crate']:11} {c['files']:6}")
    for msg in failures:
        print(f'LIMIT EXCEEDED: {msg}', file=sys.stderr)
    return 1 if failures else 0


if __name__ == '__main__':
    sys.exit(main())
