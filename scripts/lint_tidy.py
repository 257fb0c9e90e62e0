#!/usr/bin/python3
"""clang-tidy over src/ and drivers/ (scripts/lint.sh), in parallel, with a per-file result cache.

Each translation unit is checked with its command from the build's compile database. A file that
was clean is remembered under a key made of the clang-tidy version,
.clang-tidy, the command line and the file's preprocessed text with comments (clang -E -C: the
file and every header it includes, NOLINT comments included). A change to any header a file
includes, to the flags or to the checks re-checks that file; findings are never cached.

  lint_tidy.py BUILD_DIR [--jobs N] [--cache DIR] [--no-cache]
Exit status 0: no findings; 1: findings (printed); 2: usage or set-up error.
"""
import argparse
import concurrent.futures
import hashlib
import json
import os
import re
import shlex
import subprocess
import sys
import time

TIDY = "clang-tidy-22"
CLANG = "clang++-22"
# GCC-only options in the compile database are unknown to clang: not findings. clang's
# -Wconversion also means -Wsign-conversion, which GCC's (the compiler gate) does not.
EXTRA_ARGS = ["-Wno-unknown-warning-option", "-Wno-sign-conversion"]
FILES = re.compile(r"^(src|drivers)/.*\.cpp$")  # relative to the source tree


def entry_args(entry):
    return entry["arguments"] if "arguments" in entry else shlex.split(entry["command"])


def cache_key(entry, args, salt):
    """The preprocessed source with comments (what clang-tidy reads) and everything else that
    decides its result."""
    pre = [CLANG] + args[1:]
    # Replace the output and compile-only flags with -E -C to stdout.
    cleaned, skip = [], False
    for a in pre:
        if skip:
            skip = False
            continue
        if a == "-o":
            skip = True
            continue
        if a == "-c":
            continue
        cleaned.append(a)
    cleaned += ["-E", "-C", "-o", "-", *EXTRA_ARGS]
    r = subprocess.run(cleaned, cwd=entry["directory"], capture_output=True)
    if r.returncode != 0:
        return None  # let clang-tidy say what is wrong
    h = hashlib.sha256(salt)
    h.update("\0".join(args).encode())
    h.update(r.stdout)
    # And every byte of every file it includes, also inside #if branches not taken here.
    for path in sorted(set(LINE_MARKER.findall(r.stdout))):
        h.update(path + b"\0" + file_digest(path.decode(errors="replace"), entry["directory"]))
    return h.hexdigest()


LINE_MARKER = re.compile(rb'^# \d+ "([^"<>]+)"', re.M)
_digests = {}


def file_digest(path, directory):
    full = os.path.join(directory, path)
    if full not in _digests:
        try:
            with open(full, "rb") as f:
                _digests[full] = hashlib.sha256(f.read()).digest()
        except OSError:
            _digests[full] = b"missing"
    return _digests[full]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("build")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--cache", default=os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "trainmouse-lint"))
    ap.add_argument("--no-cache", action="store_true")
    o = ap.parse_args()

    db_path = os.path.join(o.build, "compile_commands.json")
    try:
        with open(db_path) as f:
            db = json.load(f)
    except (OSError, ValueError) as e:
        print(f"lint: {db_path}: {e}", file=sys.stderr)
        return 2
    source = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    entries = sorted((e for e in db if FILES.search(os.path.relpath(
        os.path.join(e["directory"], e["file"]), source))), key=lambda e: e["file"])
    if not entries:
        print(f"lint: no src/ or drivers/ files in {db_path}", file=sys.stderr)
        return 2

    lint_db = [{"directory": e["directory"], "file": e["file"], "arguments": entry_args(e)}
               for e in entries]

    try:
        version = subprocess.run([TIDY, "--version"], capture_output=True, text=True,
                                 check=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        print(f"lint: {TIDY} not found ({e}); scripts/install-deps.sh installs it",
              file=sys.stderr)
        return 2
    with open(os.path.join(source, ".clang-tidy"), "rb") as f:
        salt = version.encode() + b"\0" + f.read() + b"\0" + " ".join(EXTRA_ARGS).encode()
    if not o.no_cache:
        os.makedirs(o.cache, exist_ok=True)

    def check(e):
        t0 = time.monotonic()
        key = None if o.no_cache else cache_key(e, e["arguments"], salt)
        marker = os.path.join(o.cache, key) if key else None
        if marker and os.path.exists(marker):
            return e["file"], 0, "", True, time.monotonic() - t0
        cmd = [TIDY, "-p", o.build, "--quiet"] + [f"--extra-arg={a}" for a in EXTRA_ARGS] + \
              [e["file"]]
        r = subprocess.run(cmd, capture_output=True, text=True)
        # clang-tidy prints "N warnings generated." on stderr even when all are filtered out.
        out = r.stdout.strip()
        if r.returncode == 0 and not re.search(r"(warning|error):", out) and marker:
            with open(marker + ".tmp", "w") as f:
                f.write(e["file"] + "\n")
            os.replace(marker + ".tmp", marker)
        return e["file"], r.returncode, out + ("\n" + r.stderr.strip() if r.returncode else ""), \
            False, time.monotonic() - t0

    failed, cached, slowest = [], 0, []
    with concurrent.futures.ThreadPoolExecutor(max_workers=o.jobs) as pool:
        for file, rc, out, hit, secs in pool.map(check, lint_db):
            cached += hit
            slowest.append((secs, file))
            if rc != 0 or re.search(r"(warning|error):", out):
                failed.append(file)
                print(out)
    slowest.sort(reverse=True)
    print(f"clang-tidy: {len(lint_db)} files, {cached} unchanged since a clean check (cache "
          f"{'off' if o.no_cache else o.cache}), {len(lint_db) - cached} checked; slowest: " +
          ", ".join(f"{os.path.relpath(f, source)} {s:.0f} s" for s, f in slowest[:3]))
    if failed:
        print(f"clang-tidy: findings in {len(failed)} file(s): " +
              " ".join(os.path.relpath(f, source) for f in failed), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
