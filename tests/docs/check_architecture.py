#!/usr/bin/env python3
"""docs/architecture.md's map ("Where things are") is true to the tree, and the umbrella headers are whole.

Fails, naming each problem, when a folder of the source tree is not in the map, when a file of
libmagtrack/ is not named in it, when a folder or library file the map names does not exist, or when
magtrack/core.hpp misses a public header of core, or magtrack/magtrack.hpp one of the I/O library (or
core.hpp).
  check_architecture.py SOURCE_DIR
"""
import os
import re
import subprocess
import sys

SKIP_DIRS = {".git", "build", "__pycache__", ".pytest_cache", ".venv", "node_modules"}


def source_files(root):
    """The tree's files (relative paths): git's tracked and untracked-but-not-ignored ones in a checkout, so
    that what a running test writes beside them does not count; else every file, build folders left out."""
    try:
        listed = subprocess.run(["git", "-C", root, "ls-files", "--cached", "--others", "--exclude-standard"],
                                capture_output=True, text=True, check=True).stdout.split("\n")
        files = [f for f in listed if f and os.path.exists(os.path.join(root, f))]
        if files:
            return files
    except (OSError, subprocess.CalledProcessError):
        pass
    files = []
    for here, dirs, names in os.walk(root):
        dirs[:] = sorted(d for d in dirs if d not in SKIP_DIRS and not d.startswith("build"))
        files += [os.path.relpath(os.path.join(here, n), root) for n in names]
    return files


def tree_folders(root):
    """Every folder of the source tree that holds files (relative, with a trailing slash); folders that
    only hold folders left out."""
    return sorted({os.path.dirname(f).replace(os.sep, "/") + "/" for f in source_files(root) if os.path.dirname(f)})


def library_files(root):
    """Every file under libmagtrack/, by basename."""
    return {os.path.basename(f) for f in source_files(root) if f.replace(os.sep, "/").startswith("libmagtrack/")}


def umbrella_problems(root):
    """The public headers an umbrella header does not include."""
    problems = []
    for lib, umbrella, extra in (("core", "core.hpp", []), ("io", "magtrack.hpp", ["core.hpp"])):
        folder = os.path.join(root, "libmagtrack", lib, "include", "magtrack")
        with open(os.path.join(folder, umbrella), encoding="utf-8") as f:
            included = set(re.findall(r'#include "magtrack/([\w.]+)"', f.read()))
        wanted = {n[:-3] if n.endswith(".in") else n for n in os.listdir(folder)} - {umbrella}
        for name in sorted(wanted.union(extra) - included):
            problems.append(f"magtrack/{umbrella} does not include magtrack/{name}")
    return problems


def map_section(text):
    at = text.find("## Where things are")
    if at < 0:
        return None
    end = text.find("\n## ", at + 1)
    return text[at:] if end < 0 else text[at:end]


def main():
    if len(sys.argv) != 2:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    root = sys.argv[1]
    path = os.path.join(root, "docs", "architecture.md")
    with open(path, encoding="utf-8") as f:
        section = map_section(f.read())
    if section is None:
        print(f"{path}: no '## Where things are' section")
        return 1
    named = set(re.findall(r"`([^`\s]+)`", section))
    named_folders = {n for n in named if n.endswith("/")}
    problems = []
    for folder in tree_folders(root):
        if folder not in named_folders:
            problems.append(f"folder {folder} is not in the map")
    for name in sorted(library_files(root)):
        if name not in named and name != "CMakeLists.txt":
            problems.append(f"libmagtrack file {name} is not named in the map")
    library_part = section.split("### Everything else")[0]
    lib = library_files(root)
    for name in sorted(set(re.findall(r"`([\w.]+\.(?:hpp|cpp|in))`", library_part))):
        if name not in lib:
            problems.append(f"the map names the library file {name}, which does not exist")
    top = set(os.listdir(root))
    for folder in sorted(named_folders):  # a path from the top (not include/magtrack/ of a library)
        if folder.split("/")[0] in top and not os.path.isdir(os.path.join(root, folder)):
            problems.append(f"the map names {folder}, which does not exist")
    for p in problems:
        print(f"{path}: {p}")
    for p in umbrella_problems(root):
        print(f"libmagtrack: {p}")
        problems.append(p)
    if problems:
        return 1
    print(f"{path}: the map names all {len(tree_folders(root))} folders and {len(library_files(root))} library files")
    return 0


if __name__ == "__main__":
    sys.exit(main())
