#!/usr/bin/env python3
"""Size figures of the Rust tree (tracked files, vendor/ left out; tests/ and benches/ folders and
`#[cfg(test)]` modules do not count): the largest files, the longest functions, the
`too_many_arguments` allows and the `Result<_, String>` signatures. `benches/tree_metrics.py [DIR]`."""
import os, re, subprocess, sys
root = sys.argv[1] if len(sys.argv) > 1 else "."
files = subprocess.run(["git", "-C", root, "ls-files", "*.rs"], capture_output=True, text=True).stdout.split()
files = [f for f in files if not f.startswith("vendor/")]
def is_test_path(f):
    parts = f.split("/")
    return "tests" in parts or "benches" in parts
def strip_tests(src):
    # drop `#[cfg(test)] mod x { ... }` blocks
    out, i = [], 0
    lines = src.split("\n")
    skip_depth = None; pending = False
    kept = []
    depth = 0
    for ln in lines:
        s = ln.strip()
        if skip_depth is None:
            if s.startswith("#[cfg(test)]"):
                pending = True; continue
            if pending and re.match(r"(pub )?mod \w+\s*\{", s):
                skip_depth = depth; depth += ln.count("{") - ln.count("}"); pending = False; continue
            pending = False
            kept.append(ln); depth += ln.count("{") - ln.count("}")
        else:
            depth += ln.count("{") - ln.count("}")
            if depth <= skip_depth: skip_depth = None
    return kept
sizes, fns = [], []
allows = strings = 0
for f in files:
    if is_test_path(f): continue
    src = open(os.path.join(root, f)).read()
    lines = strip_tests(src)
    sizes.append((len(src.split("\n")) - 1, f))
    text = "\n".join(lines)
    allows += text.count("too_many_arguments")
    strings += len(re.findall(r"Result<[^<>]*(?:<[^<>]*>)?[^<>]*,\s*String>", text))
    # functions: a line with `fn name` and an opening brace somewhere after; count to matching brace
    i = 0
    while i < len(lines):
        m = re.match(r"\s*(pub(\([^)]*\))? )?(async )?(const )?(unsafe )?fn (\w+)", lines[i])
        if m:
            j, depth, opened = i, 0, False
            while j < len(lines):
                l = re.sub(r'"(\\.|[^"\\])*"', '""', lines[j]); l = re.sub(r"//.*", "", l)
                for ch in l:
                    if ch == "{": depth += 1; opened = True
                    elif ch == "}": depth -= 1
                if ";" in l and not opened and depth == 0: break
                if opened and depth <= 0: break
                j += 1
            if opened: fns.append((j - i + 1, f"{f}:{i+1} {m.group(6)}"))
            i = i + 1
        else:
            i += 1
sizes.sort(reverse=True); fns.sort(reverse=True)
print("largest non-test files:"); [print(f"  {n:5} {f}") for n, f in sizes[:5]]
print("longest non-test functions:"); [print(f"  {n:5} {f}") for n, f in fns[:10]]
print(f"too_many_arguments allows: {allows}")
print(f"Result<_, String> signatures: {strings}")
