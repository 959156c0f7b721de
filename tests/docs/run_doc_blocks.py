#!/usr/bin/python3
"""Runs the marked shell blocks of a Markdown document as written, and checks the output it shows.

The convention (docs/doc-tests.md): an HTML comment on the line right before a fenced block says what
the block is for the docs test.

    <!-- doctest: run -->                     run every command of the block, in order
    <!-- doctest: hardware -->                needs a board: not run, counted
    <!-- doctest: skip reason="..." -->       not run (slow, needs root, a synopsis...), counted with the reason
    <!-- doctest: output cmd="..." [stream=stdout|stderr] [vary="words; words"] -->
                                              the block is what `cmd` prints: run it and compare

Every ```sh / ```bash / ```shell block must carry one of the first three, so no new command escapes
the test unnoticed. Each document runs in a scratch folder of its own (with a link `examples` to the
source tree's examples/, and those given with --link, such as build/default), the build's tools first on
PATH, stdin from /dev/null.

Commands: one logical line each (a trailing backslash continues it; a here-document belongs to its
command), run by `bash -o pipefail -c`;
they must exit 0. `CMD &` starts a background job (%1, %2, ...); a job with `--listen tcp:HOST:PORT`
is given a free port instead (port 0) and the runner waits until it prints `listening on tcp:HOST:N`;
the documented HOST:PORT is then replaced by HOST:N in every later command of the document. So is a
magtrack-cli job with `--port PORT` or `--serve [HOST:]PORT` (the live view): it gets port 0, the runner
waits for `live view at http://HOST:N/`, and 127.0.0.1:PORT and localhost:PORT become ...:N.
`kill %N` sends SIGTERM to job N, which must exit 0. A command whose comment says `until Ctrl-C` is
run until its output file (`-o FILE`) holds a row, then sent SIGINT, and must exit 0.

Output: the block's lines are compared with what `cmd` printed, line by line after trailing blanks are
stripped. A line `...` stands for any number of lines. On the lines that contain one of the `vary`
words, the numbers may differ (and runs of blanks count as one): the words, the punctuation and the
count of numbers must match. Everywhere else the match is exact.
"""

import argparse
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

SHELL_LANGUAGES = {"sh", "bash", "shell"}
MARKER = re.compile(r"^\s*<!--\s*doctest:\s*(?P<body>.*?)\s*-->\s*$")
FENCE = re.compile(r"^(?P<indent>\s*)(?P<fence>```+)(?P<info>.*)$")
NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")
LISTEN_OPTION = re.compile(r"--listen\s+tcp:(?P<host>[^\s:]+):(?P<port>\d+)")
LISTENING_LINE = re.compile(r"listening on tcp:(?P<host>[^\s:]+):(?P<port>\d+)")
# magtrack-cli's live view (`view --port PORT`, `track --serve [HOST:]PORT`): started on a free port too;
# it prints "live view at http://HOST:N/".
SERVE_OPTION = re.compile(r"(?P<flag>--port\s+|--serve\s+(?:[^\s:]+:)?)(?P<port>\d+)")
LIVE_VIEW_LINE = re.compile(r"live view at http://(?P<host>[^\s/]+):(?P<port>\d+)/")
OUTPUT_FILE = re.compile(r"(?:^|\s)(?:-o|--output)\s+(?P<file>\S+)")
COMMAND_TIMEOUT_S = 180  # a bound for a hung command on a loaded machine, not a speed check
READY_TIMEOUT_S = 60


class DocError(Exception):
    """A document that breaks the convention (unmarked shell block, bad marker)."""


class Block:
    def __init__(self, path, line, info, marker, lines):
        self.path, self.line, self.info, self.lines = path, line, info, lines
        self.kind, self.attrs = marker if marker else (None, {})

    @property
    def where(self):
        return f"{self.path}:{self.line}"

    @property
    def language(self):
        return self.info.split()[0] if self.info.split() else ""


def parse_marker(body, where):
    words = shlex.split(body)
    if not words:
        raise DocError(f"{where}: empty doctest marker")
    kind, attrs = words[0], {}
    for word in words[1:]:
        key, eq, value = word.partition("=")
        if not eq:
            raise DocError(f"{where}: doctest marker word '{word}' is not key=value")
        attrs[key] = value
    allowed = {"run": set(), "hardware": set(), "skip": {"reason"}, "output": {"cmd", "stream", "vary"}}
    if kind not in allowed:
        raise DocError(f"{where}: doctest marker '{kind}': expected run, hardware, skip or output")
    for key in attrs:
        if key not in allowed[kind]:
            raise DocError(f"{where}: a '{kind}' marker takes no '{key}'")
    if kind == "skip" and not attrs.get("reason"):
        raise DocError(f"{where}: a skipped block needs reason=\"...\"")
    if kind == "output" and not attrs.get("cmd"):
        raise DocError(f"{where}: an output block needs cmd=\"...\"")
    if attrs.get("stream", "stdout") not in ("stdout", "stderr"):
        raise DocError(f"{where}: stream must be stdout or stderr")
    return kind, attrs


def parse_blocks(path, text):
    """The fenced blocks of a document, each with the marker on the line before it (if any)."""
    blocks, lines = [], text.splitlines()
    for k, line in enumerate(lines):
        if MARKER.match(line) and (k + 1 == len(lines) or not FENCE.match(lines[k + 1])):
            raise DocError(f"{path}:{k + 1}: a doctest marker must be on the line right before a fenced block")
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        marker = None
        if i > 0 and MARKER.match(lines[i - 1]):
            marker = parse_marker(MARKER.match(lines[i - 1]).group("body"), f"{path}:{i}")
        fence, start, body = m.group("fence"), i + 1, []
        i += 1
        while i < len(lines) and not lines[i].strip().startswith(fence):
            body.append(lines[i])
            i += 1
        if i == len(lines):
            raise DocError(f"{path}:{start}: the block is never closed")
        i += 1
        blocks.append(Block(path, start, m.group("info").strip(), marker, body))
    for b in blocks:
        if b.language in SHELL_LANGUAGES and b.kind not in ("run", "hardware", "skip"):
            raise DocError(f"{b.where}: a ```{b.language} block without a doctest marker: put "
                           "<!-- doctest: run --> (or hardware, or skip reason=\"...\") on the line before it")
    return blocks


HEREDOC = re.compile(r"<<-?\s*(['\"]?)([A-Za-z_][A-Za-z0-9_]*)\1")


def logical_lines(lines):
    """Command lines: backslash continuations joined, blank and comment-only lines dropped; a here-document
    (`<<'EOF'` ... `EOF`) is part of its command, its lines kept as they are."""
    out, pending, heredoc_end = [], "", None
    for line in lines:
        if heredoc_end is not None:
            out[-1] += "\n" + line
            if line.strip() == heredoc_end:
                heredoc_end = None
            continue
        if line.rstrip().endswith("\\"):
            pending += line.rstrip()[:-1] + " "
            continue
        line = pending + line
        pending = ""
        if line.strip() and not line.strip().startswith("#"):
            out.append(line.strip())
            m = HEREDOC.search(line.replace("<<<", ""))
            if m:
                heredoc_end = m.group(2)
    return out


def split_comment(command):
    """(the command without its trailing comment, the comment): a '#' that starts a word outside quotes."""
    quote = None
    for i, c in enumerate(command):
        if quote:
            if c == quote:
                quote = None
        elif c in "'\"":
            quote = c
        elif c == "#" and (i == 0 or command[i - 1] in " \t"):
            return command[:i].rstrip(), command[i + 1:].strip()
    return command, ""


class Job:
    """A background command: its output is drained by threads so it never blocks on a full pipe."""

    def __init__(self, command, cwd, env):
        self.command = command
        self.proc = subprocess.Popen(["bash", "-c", "exec " + command], cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, errors="replace",
                                     start_new_session=True)
        self.out, self.err = [], []
        self.listening = None  # (host, port) once it printed that it listens
        self.ready = threading.Event()
        self.threads = [threading.Thread(target=self._drain, args=(self.proc.stdout, self.out), daemon=True),
                        threading.Thread(target=self._drain, args=(self.proc.stderr, self.err), daemon=True)]
        for t in self.threads:
            t.start()

    def _drain(self, stream, sink):
        for line in stream:
            sink.append(line)
            m = LISTENING_LINE.search(line) or LIVE_VIEW_LINE.search(line)
            if m and self.listening is None:
                self.listening = (m.group("host"), m.group("port"))
                self.ready.set()
        self.ready.set()  # at its end too: the waiter then sees that it never listened

    def stop(self, sig=signal.SIGTERM, timeout=30):
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            code = self.proc.wait()
        for t in self.threads:
            t.join(5)
        return code


def tail(text, n=12):
    lines = text.rstrip("\n").splitlines()
    return "\n".join("    | " + l for l in lines[-n:])


class DocRunner:
    def __init__(self, path, source_dir, env, verbose, links=()):
        self.path, self.source_dir, self.env, self.verbose = path, source_dir, env, verbose
        self.scratch = tempfile.mkdtemp(prefix="magtrack_doctest_")
        os.symlink(os.path.join(source_dir, "examples"), os.path.join(self.scratch, "examples"))
        for name, target in links:  # e.g. build/default -> the build tree, as seen from the source root
            where = os.path.join(self.scratch, name)
            os.makedirs(os.path.dirname(where), exist_ok=True)
            os.symlink(os.path.abspath(target), where)
        self.jobs = []
        self.addresses = {}  # documented tcp:HOST:PORT -> the one the job listens on
        self.failures = []
        self.counts = {"commands": 0, "blocks run": 0, "outputs matched": 0, "hardware": 0, "skipped": 0}

    def fail(self, where, what):
        self.failures.append(f"{where}: {what}")
        print(f"FAIL {where}: {what}", flush=True)

    def substitute(self, command):
        for documented, actual in self.addresses.items():
            command = command.replace(documented, actual)
        return command

    def run_foreground(self, command, where):
        """Runs one command; returns (exit code, stdout, stderr)."""
        start = time.monotonic()
        try:
            p = subprocess.run(["bash", "-o", "pipefail", "-c", command], cwd=self.scratch, env=self.env,
                               stdin=subprocess.DEVNULL, capture_output=True, text=True, errors="replace",
                               timeout=COMMAND_TIMEOUT_S)
        except subprocess.TimeoutExpired as e:
            self.fail(where, f"'{command}' did not end within {COMMAND_TIMEOUT_S} s")
            return None, e.stdout or "", e.stderr or ""
        if self.verbose:
            print(f"  ran  {command}  ({time.monotonic() - start:.1f} s, exit {p.returncode})", flush=True)
        return p.returncode, p.stdout, p.stderr

    def start_job(self, command, where):
        listen = LISTEN_OPTION.search(command)
        serve = SERVE_OPTION.search(command) if not listen and "magtrack-cli" in command else None
        if listen:  # a free port instead of the documented one
            command = command[:listen.start()] + f"--listen tcp:{listen.group('host')}:0" + command[listen.end():]
        elif serve:
            command = command[:serve.start()] + serve.group("flag") + "0" + command[serve.end():]
        job = Job(command, self.scratch, self.env)
        self.jobs.append(job)
        if self.verbose:
            print(f"  job %{len(self.jobs)}  {command}", flush=True)
        if not listen and not serve:
            return True
        if not job.ready.wait(READY_TIMEOUT_S) or job.listening is None:
            code = job.stop()
            what = "listening on tcp:..." if listen else "live view at http://..."
            self.fail(where, f"'{command}' did not print '{what}' (exit {code}):\n{tail(''.join(job.err))}")
            return False
        if listen:
            documented = f"tcp:{listen.group('host')}:{listen.group('port')}"
            self.addresses[documented] = f"tcp:{job.listening[0]}:{job.listening[1]}"
        else:  # the URLs of the documented port, by every loopback name
            for name in ("127.0.0.1", "localhost"):
                self.addresses[f"{name}:{serve.group('port')}"] = f"{name}:{job.listening[1]}"
        return True

    def kill_job(self, command, where):
        m = re.fullmatch(r"kill\s+%(\d+)", command)
        if not m or not 1 <= int(m.group(1)) <= len(self.jobs):
            self.fail(where, f"'{command}': no such job")
            return False
        job = self.jobs[int(m.group(1)) - 1]
        code = job.stop(signal.SIGTERM)
        if self.verbose:
            print(f"  kill %{m.group(1)}  exit {code}", flush=True)
        if code != 0:
            self.fail(where, f"job '{job.command}' exited {code} on SIGTERM:\n{tail(''.join(job.err))}")
            return False
        return True

    def run_until_ctrl_c(self, command, where):
        m = OUTPUT_FILE.search(command)
        if not m or m.group("file") == "-":
            self.fail(where, f"'{command}': an 'until Ctrl-C' command needs -o FILE (the runner waits for a row in it)")
            return False
        target = os.path.join(self.scratch, m.group("file"))
        job = Job(command, self.scratch, self.env)
        deadline = time.monotonic() + READY_TIMEOUT_S
        rows = 0
        while job.proc.poll() is None and time.monotonic() < deadline:
            if os.path.exists(target):
                with open(target, errors="replace") as f:
                    rows = sum(1 for _ in f) - 1
                if rows >= 1:
                    break
            time.sleep(0.05)
        code = job.stop(signal.SIGINT)
        if self.verbose:
            print(f"  ran  {command}  until a row, then Ctrl-C: exit {code}", flush=True)
        if rows < 1 or code != 0:
            self.fail(where, f"'{command}': {rows} rows in {m.group('file')}, exit {code} after Ctrl-C:\n"
                             f"{tail(''.join(job.err))}")
            return False
        return True

    def run_command(self, raw, where):
        # A here-document's body is no comment: only the command's first line is looked at for one.
        first, newline, body = raw.partition("\n")
        command, comment = split_comment(first)
        command += newline + body
        command = self.substitute(command)
        self.counts["commands"] += 1
        if command.endswith("&") and not command.endswith("&&"):
            return self.start_job(command[:-1].strip(), where)
        if re.match(r"kill\s+%", command):
            return self.kill_job(command, where)
        if "until Ctrl-C" in comment:
            return self.run_until_ctrl_c(command, where)
        code, out, err = self.run_foreground(command, where)
        if code is None:
            return False
        if code != 0:
            self.fail(where, f"'{command}' exited {code}:\n{tail(err or out)}")
            return False
        return True

    def run_block(self, block):
        self.counts["blocks run"] += 1
        for command in logical_lines(block.lines):
            if not self.run_command(command, block.where):
                return  # the rest of the block builds on this command

    def check_output(self, block):
        command = self.substitute(block.attrs["cmd"])
        code, out, err = self.run_foreground(command, block.where)
        if code != 0:
            self.fail(block.where, f"'{command}' exited {code}:\n{tail(err or out)}")
            return
        actual = out if block.attrs.get("stream", "stdout") == "stdout" else err
        vary = [w.strip() for w in block.attrs.get("vary", "").split(";") if w.strip()]
        problem = compare_output(block.lines, actual.splitlines(), vary)
        if problem:
            self.fail(block.where, f"the output of '{command}' no longer matches: {problem}\n  it printed:\n{tail(actual, 40)}")
        else:
            self.counts["outputs matched"] += 1

    def run(self, blocks):
        try:
            for b in blocks:
                if b.kind == "run":
                    self.run_block(b)
                elif b.kind == "output":
                    self.check_output(b)
                elif b.kind == "hardware":
                    self.counts["hardware"] += 1
                    print(f"hardware {b.where}: needs a board, not run ({len(logical_lines(b.lines))} commands)")
                elif b.kind == "skip":
                    self.counts["skipped"] += 1
                    print(f"not run  {b.where}: {b.attrs['reason']}")
        finally:
            for job in self.jobs:
                if job.proc.poll() is None:
                    self.fail(self.path, f"job '{job.command}' still running at the end: stopped")
                    job.stop()
        return not self.failures


def shape(line):
    """A line with its numbers taken out and its blank runs collapsed: what must match on a vary line."""
    return re.sub(r"\s+", " ", NUMBER.sub("#", line)).strip()


def lines_match(expected, actual, vary):
    if expected == actual:
        return True
    if any(w in expected for w in vary):
        return shape(expected) == shape(actual)
    return False


def compare_output(expected, actual, vary):
    """None when they match, else what differs first."""
    expected = [l.rstrip() for l in expected]
    actual = [l.rstrip() for l in actual]
    while actual and not actual[-1]:
        actual.pop()
    best = [0, None]  # the furthest expected line reached, and the actual line there

    def match(i, j):  # recursion only at each "...", so long outputs do not nest deeply
        while i < len(expected) and expected[i].strip() != "...":
            if i > best[0]:
                best[0], best[1] = i, j
            if j >= len(actual) or not lines_match(expected[i], actual[j], vary):
                return False
            i, j = i + 1, j + 1
        if i > best[0]:
            best[0], best[1] = i, j
        if i == len(expected):
            return j == len(actual)
        return any(match(i + 1, k) for k in range(j, len(actual) + 1))

    if match(0, 0):
        return None
    i, j = best
    if i < len(expected):
        got = repr(actual[j]) if j is not None and j < len(actual) else "the end of the output"
        return f"shown line {i + 1} {expected[i]!r} does not match {got}"
    return f"the output goes on after the shown lines ({actual[j]!r})" if j is not None and j < len(actual) else "it differs"


def self_test():
    """The matcher's own checks: a test that cannot fail is no test."""
    ok = True

    def check(cond, what):
        nonlocal ok
        if not cond:
            ok = False
            print(f"self-test FAIL: {what}")

    check(compare_output(["a 1", "b"], ["a 1", "b"], []) is None, "equal lines match")
    check(compare_output(["a 1"], ["a 2"], []) is not None, "a changed number fails without vary")
    check(compare_output(["t 1.5 us"], ["t  12.25 us"], ["t "]) is None, "a vary line takes other numbers")
    check(compare_output(["t 1.5 us"], ["t 1.5 ms"], ["t "]) is not None, "a vary line still needs its words")
    check(compare_output(["t 1.5 us"], ["t 1.5 2 us"], ["t "]) is not None, "a vary line needs the count of numbers")
    check(compare_output(["a", "...", "z"], ["a", "b", "c", "z"], []) is None, "... takes lines")
    check(compare_output(["a", "..."], ["a"], []) is None, "... takes no line")
    check(compare_output(["a"], ["a", "b"], []) is not None, "extra output fails")
    long = [f"row {k}" for k in range(5000)]
    check(compare_output(long, long, []) is None, "a long output matches without deep recursion")
    check(compare_output(["row 0", "...", "row 4999"], long, []) is None, "... spans a long output")
    check(compare_output(["a", "b"], ["a"], []) is not None, "missing output fails")
    check(split_comment("echo '#x' # c") == ("echo '#x'", "c"), "a quoted # is no comment")
    check(logical_lines(["a \\", "  b", "# c", ""]) == ["a    b"], "continuations join, comments go")
    check(logical_lines(["python3 - <<'EOF'", "# kept", "x = 1", "EOF", "echo b"]) ==
          ["python3 - <<'EOF'\n# kept\nx = 1\nEOF", "echo b"], "a here-document stays with its command")
    try:
        parse_blocks("t.md", "```sh\nls\n```\n")
        check(False, "an unmarked shell block is refused")
    except DocError:
        pass
    blocks = parse_blocks("t.md", "<!-- doctest: skip reason=\"slow\" -->\n```sh\nls\n```\n```\nout\n```\n")
    check([b.kind for b in blocks] == ["skip", None], "markers attach to the next block only")
    for bad in ("<!-- doctest: run -->\n\n```sh\nls\n```\n", "<!-- doctest: output cmd=ls varry=x -->\n```\nx\n```\n",
                "<!-- doctest: skip -->\n```sh\nls\n```\n", "<!-- doctest: runn -->\n```sh\nls\n```\n"):
        try:
            parse_blocks("t.md", bad)
            check(False, f"a bad marker is refused: {bad!r}")
        except DocError:
            pass
    m = SERVE_OPTION.search("magtrack-cli view --simulate --port 7790 -q")
    check(m is not None and m.group("port") == "7790", "view --port is found")
    m = SERVE_OPTION.search("magtrack-cli track --simulate --serve 127.0.0.1:8080 -o x.csv")
    check(m is not None and m.group("port") == "8080" and m.group("flag") == "--serve 127.0.0.1:", "--serve HOST:PORT is found")
    m = LIVE_VIEW_LINE.search("magtrack-cli: live view at http://127.0.0.1:45097/ (poses: ...)")
    check(m is not None and m.group("port") == "45097", "the live view's URL line is read")
    print("self-test", "passed" if ok else "FAILED")
    return ok


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("docs", nargs="*", help="Markdown files")
    ap.add_argument("--source-dir", help="the source tree (examples/ is linked into each scratch folder)")
    ap.add_argument("--path", action="append", default=[], help="a folder to put first on PATH (repeatable)")
    ap.add_argument("--env", action="append", default=[], help="NAME=VALUE for the commands (repeatable)")
    ap.add_argument("--link", action="append", default=[],
                    help="NAME=TARGET: a link NAME in each scratch folder (e.g. build/default=the build tree)")
    ap.add_argument("--self-test", action="store_true", help="check the runner's own matching rules")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args()
    if args.self_test:
        return 0 if self_test() else 1
    if not args.docs or not args.source_dir:
        ap.error("give the documents and --source-dir")
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([os.path.abspath(p) for p in args.path] + [env.get("PATH", "/usr/bin:/bin")])
    for kv in args.env:
        name, _, value = kv.partition("=")
        env[name] = value
    all_ok = True
    for doc in args.docs:
        name = os.path.relpath(doc, args.source_dir)
        start = time.monotonic()
        try:
            with open(doc, encoding="utf-8") as f:
                blocks = parse_blocks(name, f.read())
        except (OSError, DocError) as e:
            print(f"FAIL {e}")
            all_ok = False
            continue
        links = [tuple(kv.split("=", 1)) for kv in args.link]
        runner = DocRunner(name, os.path.abspath(args.source_dir), env, args.verbose, links)
        ok = runner.run(blocks)
        counts = ", ".join(f"{v} {k}" for k, v in runner.counts.items())
        kept = f" (scratch folder kept: {runner.scratch})" if not ok else ""
        if ok:
            shutil.rmtree(runner.scratch, ignore_errors=True)
        print(f"{name}: {'ok' if ok else 'FAILED'}: {counts}; {time.monotonic() - start:.1f} s{kept}")
        all_ok = all_ok and ok
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
