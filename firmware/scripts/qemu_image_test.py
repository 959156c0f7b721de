#!/usr/bin/env python3
"""Tests of magtrack-fw-qemu.elf (the real application with simulated sensors, board/qemu_netduinoplus2)
on QEMU's netduinoplus2, USART1 on a TCP socket.

track: tracks the magnet through it with the host tools: `magtrack-cli info` identifies the board,
  `config --rate` sets the rate, `track` streams 300 frames and fits them with the nominal calibration.
  Passes when every frame is decoded (none rejected), at least 95 % converge, the poses lie on the
  scene's 10 mm circle at z = 26 mm, and the frames come at the set rate by the host's clock (so the
  image's millisecond clock runs at the wall rate).
commands: while binary frames stream at 100 Sa/s, 200 rounds of `status`, `stop`, `start` sent in one
  burst each (faster than the console task reads them, while sensor ticks run): every command is
  answered, in order, the reply lines intact, and frames stream again after every `start`.

Every wait is for an event: QEMU starts paused (-S) and daemonized, so it returns once its sockets
listen (or fails at once when the port is taken: another port is tried); this script connects to the
serial port, lets the guest run (QMP "cont") and reads the boot banner, so the board is listening before
the first command (bytes sent before the firmware enables USART1 are dropped).

smoke: the board's own image (magtrack-fw.elf, no sensors under QEMU, which does not emulate the F4's
  GPIO): identity, map, a refused and an accepted rate, `start` refused without sensors, 200 `status` in
  bursts of 10 (faster than the console task reads them: received by the USART1 interrupt into the
  ring), then the fault path (`fault`, the reset, the next boot's `status` names the UsageFault) and the
  bootloader entry (`dfu`: QEMU has no system memory, so the jump bus-faults at 0x1FFF0000 and the next
  boot's `status` says so). Each command waits for its reply, each reset for the next boot's banner.

usage: qemu_image_test.py track <magtrack-fw-qemu.elf> <magtrack-cli> [qemu-system-arm]
       qemu_image_test.py commands <magtrack-fw-qemu.elf> [qemu-system-arm]
       qemu_image_test.py smoke <magtrack-fw.elf> [qemu-system-arm]
Exit code 77 (ctest: skipped) when qemu-system-arm is not installed.
"""
import csv
import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile

RATE = 100
FRAMES = 300
BOOT_TIMEOUT_S = 20  # a bound on a failure, not a wait: the banner ends it


def fail(message, outputs=()):
    print(f"FAILED: {message}")
    for name, text in outputs:
        print(f"---- {name}\n{text}")
    sys.exit(1)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_qemu(qemu, elf, work):
    """QEMU paused, daemonized: returns (port, pid, qmp socket path) once its sockets listen."""
    pidfile, qmp = os.path.join(work, "qemu.pid"), os.path.join(work, "qmp.sock")
    for attempt in range(20):
        port = free_port()
        r = subprocess.run([qemu, "-M", "netduinoplus2", "-display", "none", "-monitor", "none", "-S",
                            "-kernel", elf, "-serial", f"tcp:127.0.0.1:{port},server=on,wait=off",
                            "-qmp", f"unix:{qmp},server=on,wait=off", "-daemonize", "-pidfile", pidfile],
                           capture_output=True, text=True)
        if r.returncode == 0:
            with open(pidfile) as f:
                return port, int(f.read().strip()), qmp
        if not re.search(r"address already in use|failed to bind|available port", r.stderr, re.I):
            fail(f"QEMU did not start: {r.stderr.strip()}")
    fail("QEMU found no free port in 20 attempts")


def qmp_command(sock_path, command):
    with socket.socket(socket.AF_UNIX) as s:
        s.settimeout(BOOT_TIMEOUT_S)
        s.connect(sock_path)
        f = s.makefile("rw")
        json.loads(f.readline())  # greeting
        for c in ("qmp_capabilities", command):
            f.write(json.dumps({"execute": c}) + "\n")
            f.flush()
            while True:  # skip events until the command's reply
                reply = json.loads(f.readline())
                if "return" in reply or "error" in reply:
                    break
            if "error" in reply:
                fail(f"QMP {c}: {reply['error']}")


def boot(port, qmp):
    """Lets the paused guest run while connected to its serial port; returns its boot banner."""
    with socket.create_connection(("127.0.0.1", port), timeout=BOOT_TIMEOUT_S) as s:
        qmp_command(qmp, "cont")
        seen = b""
        while b" ready\r\n" not in seen:
            try:
                chunk = s.recv(256)
            except socket.timeout:
                chunk = b""
            if not chunk:
                fail(f"no boot banner within {BOOT_TIMEOUT_S} s (got {seen!r})")
            seen += chunk
        return seen.decode(errors="replace").strip()


def run(cli, *args):
    r = subprocess.run([cli, *args], capture_output=True, text=True, timeout=60)
    out = r.stdout + r.stderr
    if r.returncode != 0:
        fail(f"magtrack-cli {' '.join(args)} exited {r.returncode}", [("output", out)])
    return out


def frames_per_second(rows):
    """The board's frame rate by the host's clock: sequence numbers advance at the board's rate (skipped
    slots included), time_s is the host's receive time. The least-squares slope of seq over time, so a
    frame received late (a busy host) moves it by a fraction of what it would move the end points'."""
    t = [float(r["time_s"]) for r in rows]
    q = [float(r["seq"]) for r in rows]
    tm, qm = sum(t) / len(t), sum(q) / len(q)
    return sum((a - tm) * (b - qm) for a, b in zip(t, q)) / sum((a - tm) ** 2 for a in t)


def check_rows(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if len(rows) != FRAMES:
        fail(f"{len(rows)} rows, expected {FRAMES}")
    converged = [r for r in rows if r["status"] == "converged"]
    off_radius = max(abs(math.hypot(float(r["x_mm"]), float(r["y_mm"])) - 10.0) for r in converged)
    off_height = max(abs(float(r["z_mm"]) - 26.0) for r in converged)
    measured = frames_per_second(rows)
    print(f"qemu_image_test: {len(rows)} rows, {len(converged)} converged; converged poses within {off_radius:.3f} mm "
          f"of the circle's radius and {off_height:.3f} mm of its height; {measured:.1f} frames/s by the host's "
          f"clock at rate {RATE} (the board's clock runs {measured / RATE:.3f} x the wall clock)")
    if len(converged) < 0.95 * FRAMES:
        fail(f"{len(converged)} of {FRAMES} frames converged, fewer than 95 %")
    if off_radius > 0.2 or off_height > 0.2:
        fail("a converged pose is more than 0.2 mm off the scene's circle")
    if not 0.9 * RATE <= measured <= 1.1 * RATE:
        fail(f"{measured:.1f} frames/s is more than 10 % off the set rate {RATE}")


class Stream:
    """The board's byte stream cut as docs/protocol.md says: at every 0xFF (a frame) and every CR LF (a
    line); a frame never holds CR, a line never holds 0xFF."""

    def __init__(self, sock):
        self.sock, self.buf, self.frames, self.lines = sock, b"", 0, []

    def read_some(self):
        try:
            chunk = self.sock.recv(4096)
        except socket.timeout:
            chunk = b""
        if not chunk:
            fail(f"the board went quiet (no byte within {BOOT_TIMEOUT_S} s); lines so far: {self.lines[-5:]}")
        self.buf += chunk
        while True:
            ff, crlf = self.buf.find(b"\xff"), self.buf.find(b"\r\n")
            if ff < 0 and crlf < 0:
                return
            if ff >= 0 and (crlf < 0 or ff < crlf):
                self.frames += 1
                self.buf = self.buf[ff + 1:]
            else:
                self.lines.append(self.buf[:crlf].decode(errors="replace"))
                self.buf = self.buf[crlf + 2:]


def commands_while_streaming(port):
    rounds = 200
    with socket.create_connection(("127.0.0.1", port), timeout=BOOT_TIMEOUT_S) as s:
        stream = Stream(s)

        def expect(n_lines):
            while len(stream.lines) < n_lines:
                stream.read_some()

        s.sendall(b"stop\r\nbin\r\nrate 100\r\nstart\r\n")
        expect(4)
        if stream.lines != ["ok stop", "ok binary", "ok rate 100", "ok start"]:
            fail(f"set-up replies: {stream.lines}")
        for i in range(rounds):
            frames = stream.frames
            while stream.frames == frames:  # streaming: a frame since the last start
                stream.read_some()
            s.sendall(b"status\r\nstop\r\nstart\r\n")
            expect(4 + 3 * (i + 1))
        s.sendall(b"stop\r\n")
        expect(4 + 3 * rounds + 1)
    replies = stream.lines[4:]
    for i in range(rounds):
        status, stop, start = replies[3 * i: 3 * i + 3]
        if not status.startswith("ok status frames=") or not status.endswith("fault=none") or stop != "ok stop" \
                or start != "ok start":
            fail(f"round {i}: replies {replies[3 * i: 3 * i + 3]}")
    print(f"qemu_image_test: {rounds} rounds of status/stop/start while streaming: all {3 * rounds} commands "
          f"answered in order; {stream.frames} frames in between; last {replies[-4]}")


def smoke(port):
    with socket.create_connection(("127.0.0.1", port), timeout=BOOT_TIMEOUT_S) as s:
        stream = Stream(s)
        seen = [0]  # lines already matched or skipped

        def expect(pattern):
            """The next line matching `pattern` (lines before it are skipped: a banner has several)."""
            while True:
                while seen[0] < len(stream.lines):
                    line = stream.lines[seen[0]]
                    seen[0] += 1
                    if re.search(pattern, line):
                        return line
                stream.read_some()

        def command(text, pattern):
            s.sendall(text.encode() + b"\r\n")
            return expect(pattern)

        command("id", r"^ok magtrack-fw [0-9.]+ stm32f405 k=0")
        command("map", r"^ok map 0x00 k=0")
        command("rate 0", r"^err out of range")
        command("rate 150", r"^ok rate 150")
        command("start", r"^err no sensors")
        command("status", r"^ok status frames=0 .* rate=150 .* fault=none")
        bursts, per_burst = 20, 10
        for _ in range(bursts):
            first = len(stream.lines)
            s.sendall(b"status\r\n" * per_burst)
            while len(stream.lines) < first + per_burst:
                stream.read_some()
            replies = stream.lines[first:first + per_burst]
            if any(not re.search(r"^ok status frames=0 .* fault=none$", r) for r in replies):
                fail(f"a burst of {per_burst} status: {replies}")
            seen[0] = len(stream.lines)
        command("fault", r"^ok fault: the board faults on purpose and resets")
        expect(r"magtrack-fw [0-9.]+ ready")
        fault = command("status", r"^ok status ")
        if not re.search(r"fault=usagefault fault_pc=0x08[0-9a-f]* .*fault_cfsr=0x00010000", fault):
            fail(f"the boot after `fault` does not name the UsageFault: {fault}")
        command("dfu", r"^ok dfu: restarting into the ROM bootloader")
        expect(r"magtrack-fw [0-9.]+ ready")
        dfu = command("status", r"^ok status ")
        if not re.search(r"fault=hardfault .*fault_bfar=0x1fff0000", dfu):
            fail(f"the boot after `dfu` does not show the jump into system memory: {dfu}")
    print(f"qemu_image_test: {bursts * per_burst} status in bursts of {per_burst} answered; fault path: {fault}; "
          f"dfu: {dfu}")


def track(cli, port):
    device = f"tcp:127.0.0.1:{port}"
    info = run(cli, "info", "-d", device)
    if "qemu-netduinoplus2" not in info or not re.search(r"^sensors +K = 8, map 0xFF", info, re.M):
        fail("info does not show the QEMU board with 8 sensors", [("info", info)])
    config = run(cli, "config", "-d", device, "--rate", str(RATE))
    if not re.search(rf"^rate +{RATE} Sa/s", config, re.M):
        fail(f"the board did not confirm rate {RATE}", [("config", config)])
    with tempfile.TemporaryDirectory(prefix="magtrack-qemu-track-") as out:
        csv_path = os.path.join(out, "track.csv")
        output = run(cli, "track", device, "--frames", str(FRAMES), "-o", csv_path)
        # At least FRAMES: the chunk that completes the run may carry a frame more, decoded but not tracked.
        decoded = re.search(r"decoder +(\d+) frames decoded, 0 rejected", output)
        if not decoded or int(decoded.group(1)) < FRAMES:
            fail(f"not {FRAMES} frames decoded without a rejected one", [("track", output)])
        print("\n".join(l for l in output.splitlines() if re.match(r"\s*(decoder|fits)", l)))
        check_rows(csv_path)


def main():
    args = sys.argv[1:]
    needs = {"track": 3, "commands": 2, "smoke": 2}
    if not args or args[0] not in needs or len(args) < needs[args[0]]:
        sys.exit(__doc__)
    mode, elf = args[0], args[1]
    cli = args[2] if mode == "track" else None
    qemu = args[needs[mode]] if len(args) > needs[mode] else "qemu-system-arm"
    if shutil.which(qemu) is None:
        print(f"SKIPPED: {qemu} not found (Debian: apt-get install qemu-system-arm); the QEMU image was not run")
        sys.exit(77)
    work = tempfile.mkdtemp(prefix="magtrack-qemu-")
    pid = None
    try:
        port, pid, qmp = start_qemu(qemu, elf, work)
        print(f"qemu_image_test: {boot(port, qmp)} (serial on tcp:127.0.0.1:{port})")
        if mode == "track":
            track(cli, port)
        elif mode == "smoke":
            smoke(port)
        else:
            commands_while_streaming(port)
        print(f"qemu_image_test {mode}: ok")
    finally:
        if pid is not None:
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
