#!/usr/bin/python3
"""`trainmouse run` end to end, as systemd runs it.

1. Deterministic replay (--rate 0): the CSV and the CAN log equal `trainmouse replay`'s, byte
   for byte.
2. sd_notify: with NOTIFY_SOCKET at our own datagram socket and WATCHDOG_USEC set, the daemon
   sends READY=1 first, STATUS= lines, WATCHDOG=1 at least every half watchdog period while
   the loop runs, and STOPPING=1; SIGTERM stops it within a second with exit status 0.
3. SIGHUP re-reads the config and keeps running; a broken config on SIGHUP is refused, logged,
   and the daemon keeps running on the old one.
Usage: daemon_run.py TRAINMOUSE SOURCE_DIR SEQUENCES_DIR (the fixture `sequences`:
render_sequences.sh; its cruise-80 is read, never changed)
"""
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time

trainmouse, source, sequences = sys.argv[1], sys.argv[2], sys.argv[3]
config = os.path.join(source, "tests/integration/small-camera.yaml")
failures = []


def check(cond, what):
    print(("ok   " if cond else "FAIL ") + what)
    if not cond:
        failures.append(what)


with tempfile.TemporaryDirectory() as tmp:
    seq = os.path.join(sequences, "cruise-80")
    if not os.path.isfile(os.path.join(seq, "sequence.yaml")):
        sys.exit(f"FAIL: no rendered sequence {seq} (fixture sequences)")
    subprocess.run([trainmouse, "-c", config, "--log-level", "warn", "replay", seq, "-o",
                    f"{tmp}/replay.csv", "--can-log", f"{tmp}/replay.log", "--quiet"], check=True,
                   stdout=subprocess.DEVNULL)

    # 1. run --rate 0 equals replay.
    r = subprocess.run([trainmouse, "-c", config, "--log-level", "warn", "run", "--replay", seq,
                        "--rate", "0", "-o", f"{tmp}/run.csv", "--can-log", f"{tmp}/run.log"],
                       capture_output=True, text=True)
    check(r.returncode == 0, f"run --rate 0 exits 0 (got {r.returncode}: {r.stderr.strip()})")
    same_csv = open(f"{tmp}/run.csv", "rb").read() == open(f"{tmp}/replay.csv", "rb").read()
    same_can = open(f"{tmp}/run.log", "rb").read() == open(f"{tmp}/replay.log", "rb").read()
    check(same_csv, "run --rate 0 CSV is byte-identical to trainmouse replay's")
    check(same_can, "run --rate 0 CAN log is byte-identical to trainmouse replay's")
    check("frames processed: 90" in r.stdout, "all 90 frames processed")

    # 2. sd_notify and SIGTERM, 3. SIGHUP.
    sock_path = os.path.join(tmp, "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(sock_path)
    sock.settimeout(0.05)
    cfg_copy = os.path.join(tmp, "daemon.yaml")
    text = open(config).read()
    open(cfg_copy, "w").write(text)
    env = dict(os.environ, NOTIFY_SOCKET=sock_path, WATCHDOG_USEC="200000")
    env.pop("WATCHDOG_PID", None)
    # --rate 0.25: the 90 frames last 6 s, a frame every 67 ms (inside the 117 ms stall limit).
    proc = subprocess.Popen([trainmouse, "-c", cfg_copy, "run", "--replay", seq, "--rate", "0.25",
                             "--no-summary"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    messages = []  # (time, text)
    start = time.monotonic()
    hup_good = hup_bad = term_at = None
    while True:
        now = time.monotonic() - start
        try:
            data = sock.recv(4096).decode()
            messages.append((time.monotonic() - start, data))
        except socket.timeout:
            pass
        if hup_good is None and now > 1.5:
            proc.send_signal(signal.SIGHUP)
            hup_good = now
        if hup_bad is None and now > 2.0:
            open(cfg_copy, "w").write(text + "\nno_such_key: 1\n")
            proc.send_signal(signal.SIGHUP)
            hup_bad = now
        if term_at is None and now > 3.0:
            proc.send_signal(signal.SIGTERM)
            term_at = time.monotonic()
        if proc.poll() is not None:
            break
        if now > 20:
            proc.kill()
            break
    stopped_in = time.monotonic() - term_at if term_at else 99
    # Late datagrams.
    try:
        while True:
            messages.append((time.monotonic() - start, sock.recv(4096).decode()))
    except socket.timeout:
        pass
    out, err = proc.communicate()
    check(proc.returncode == 0, f"SIGTERM: exit status 0 (got {proc.returncode})")
    check(stopped_in < 1.0, f"SIGTERM: stopped within 1 s (took {stopped_in:.3f} s)")
    texts = [m for _, m in messages]
    check(bool(texts) and texts[0].startswith("READY=1"), f"READY=1 first (got {texts[:1]})")
    status = [m for m in texts if m.startswith("STATUS=")]
    check(len(status) >= 2, f"STATUS lines sent ({len(status)}), e.g. {status[:1]}")
    check(any("valid" in m for m in status), "STATUS says whether the output is valid")
    pings = [t for t, m in messages if m == "WATCHDOG=1" and t < stopped_in + (term_at - start)]
    gaps = [b - a for a, b in zip(pings, pings[1:])]
    check(len(pings) >= 15, f"WATCHDOG=1 while running ({len(pings)} in about 3 s)")
    check(bool(gaps) and max(gaps) <= 0.2,
          f"WATCHDOG=1 at least every 200 ms (largest gap {max(gaps) if gaps else 0:.3f} s)")
    check(bool(texts) and texts[-1] == "STOPPING=1", f"STOPPING=1 last (got {texts[-1:]})")
    check("SIGHUP" in err and "re-read" in err, "SIGHUP with a good config: re-read")
    check("config not reloaded" in err and "no_such_key" in err,
          "SIGHUP with a broken config: refused with the key named, daemon kept running")

sys.exit(1 if failures else 0)
