"""A fault soak of the bench: `cannula emulate bench` with one fault a minute,
cycling through an Aurora unplug, a board stall, a burst of bad CRC, a board
that answers NAK, a flood of unauthenticated datagrams (10,000 a second on
loopback, 2 s) and a replayed valid datagram, while `cannula record` takes
keyed UDP commands from a sender here (20 Hz, signed with Python's hmac).
Then it checks, reading the log with mcap-ros2-support (not our reader):
every fault is marked on /cannula/events, gaps lie only inside fault windows,
no dropped datagram moved a joint, the recorder's memory stayed flat, and the
log is analyzable (`cannula errors`). Prints one JSON object.
Usage: bench_soak.py CANNULA_BIN MINUTES WORKDIR"""
import hashlib
import hmac
import json
import math
import os
import re
import socket
import subprocess
import sys
import threading
import time

from mcap_ros2.reader import read_ros2_messages

binary, minutes, work = sys.argv[1], float(sys.argv[2]), sys.argv[3]
os.makedirs(work, exist_ok=True)
duration = 60.0 * minutes
KINDS = ["aurora:unplug", "board:stall", "aurora:crc", "board:nak", "flood", "replay"]
WINDOW_S = {"aurora:unplug": 5.0, "board:stall": 3.0, "aurora:crc": 2.0, "board:nak": 2.0, "flood": 2.0, "replay": 1.0}
# One fault a minute, 20 s into it; a soak shorter than six minutes has the
# six kinds evenly spread after its first 10 s.
faults = []
if minutes >= 6:
    starts = [60.0 * m + 20.0 for m in range(int(minutes)) if 60.0 * m + 30.0 < duration]
else:
    starts = [10.0 + k * (duration - 20.0) / 6.0 for k in range(6)]
for k, t in enumerate(starts):
    kind = KINDS[k % len(KINDS)]
    faults.append((kind, round(t, 1), WINDOW_S[kind]))

key_path = os.path.join(work, "soak.key")
if os.path.exists(key_path):
    os.remove(key_path)
fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
os.write(fd, (os.urandom(32).hex() + "\n").encode())
os.close(fd)
key = bytes.fromhex(open(key_path).read().strip())

emu_args = [binary, "emulate", "bench", "--board", "tcp:127.0.0.1:0", "--aurora-link", os.path.join(work, "aurora")]
for kind, start, width in faults:
    if kind.startswith(("aurora:", "board:")):
        emu_args += ["--fault", f"{kind}@{start}+{width}"]
emu = subprocess.Popen(emu_args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
aurora = board = None
for line in emu.stdout:
    line = line.strip()
    if line.startswith("aurora "):
        aurora = line.split(" ", 1)[1]
    elif line.startswith("encoder-board "):
        board = line.split(" ", 1)[1]
    elif line == "ready":
        break

log = os.path.join(work, "soak.mcap")
rec = subprocess.Popen(
    [binary, "record", "--commands", f"udp:127.0.0.1:0?key={key_path}", "--tracker", f"aurora:{aurora}",
     "--encoders", board, "--duration", str(duration), "--force", "--out", log],
    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
port = None
err_lines = []
for line in rec.stderr:
    err_lines.append(line)
    m = re.search(r"listening for commands on udp:127\.0\.0\.1:(\d+)", line)
    if m:
        port = int(m.group(1))
        break
threading.Thread(target=lambda: err_lines.extend(rec.stderr), daemon=True).start()
to = ("127.0.0.1", port)
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)


def sign(command, seq):
    body = json.dumps({**command, "seq": seq}).encode()
    return body + b" hmac=" + hmac.new(key, body, hashlib.sha256).hexdigest().encode()


# The valid stream: a slow distal sine (0.3 rad, 20 s period, 0.094 rad/s), 20 Hz.
FORGED_DISTAL = 1.2  # never sent validly
memory = []
sent = {"valid": 0, "forged": 0, "replayed": 0}
# A valid datagram, taken once when the rest at home ends (signed then, with
# the stream's next seq); the stream then holds the proximal at 0, so a replay
# of it that was taken would move the proximal again.
REST_S = 8.0
replay_me = None
sock.sendto(sign({"arm1/distal": 0.0}, 1), to)
sent["valid"] += 1
t0 = time.monotonic()
seq = 10
replay_taken = False
pid = rec.pid
fault_at = {start: (kind, width) for kind, start, width in faults}
done_faults = set()
next_mem = 0.0
while rec.poll() is None:
    now = time.monotonic() - t0
    if now > duration + 5:
        break
    seq += 1
    if now >= REST_S and not replay_taken:
        replay_me = sign({"arm1/proximal": 0.2}, seq)
        seq += 1
        sock.sendto(replay_me, to)
        sent["valid"] += 1
        replay_taken = True
        # Alone this round: the next datagram, 50 ms on, brings the proximal back.
        time.sleep(0.05)
        continue
    # At rest at home first (registration), then the sine.
    q = 0.3 * math.sin(2 * math.pi * (now - REST_S) / 20.0) if now >= REST_S else 0.0
    sock.sendto(sign({"arm1/distal": q, "arm1/proximal": 0.0}, seq), to)
    sent["valid"] += 1
    for start, (kind, width) in fault_at.items():
        if start in done_faults or now < start:
            continue
        done_faults.add(start)
        if kind == "flood":
            forged = json.dumps({"arm1/distal": FORGED_DISTAL, "seq": 10**15}).encode() + b" hmac=" + b"0" * 64
            end = time.monotonic() + width
            while time.monotonic() < end:
                burst = time.monotonic()
                for _ in range(100):
                    sock.sendto(forged, to)
                    sent["forged"] += 1
                pause = 0.01 - (time.monotonic() - burst)
                if pause > 0:
                    time.sleep(pause)
        elif kind == "replay" and replay_me is not None:
            for _ in range(10):
                sock.sendto(replay_me, to)
                sent["replayed"] += 1
    if now >= next_mem:
        try:
            with open(f"/proc/{pid}/status") as f:
                rss = int(re.search(r"VmRSS:\s+(\d+)", f.read()).group(1))
            memory.append((round(now, 1), rss))
        except (OSError, AttributeError):
            pass
        next_mem = now + max(5.0, duration / 60.0)
    time.sleep(0.05)
rec.wait()
emu.kill()
emu.wait()

# What the log says (mcap-ros2-support).
events = []
for m in read_ros2_messages(log, topics=["/cannula/events"]):
    e = m.ros_msg
    events.append((m.log_time_ns, e.source, e.kind, e.text))
start_ns = None
for m in read_ros2_messages(log, topics=["/cannula/joints/commanded"]):
    start_ns = m.log_time_ns
    break
ev = [((t - start_ns) * 1e-9, s, k, x) for t, s, k, x in events]
commanded_distal_max = -1e9
proximal_after_start = []
proximal_max = 0.0
for m in read_ros2_messages(log, topics=["/cannula/joints/commanded"]):
    msg = m.ros_msg
    d = dict(zip(msg.name, msg.position))
    commanded_distal_max = max(commanded_distal_max, d["arm1/distal"])
    proximal_max = max(proximal_max, d["arm1/proximal"])
    # The one valid proximal command is taken at the end of the rest (a few
    # seconds before REST_S of log time, which starts when the devices are up).
    if (m.log_time_ns - start_ns) * 1e-9 > REST_S + 5:
        proximal_after_start.append(d["arm1/proximal"])

marked = {}
for kind, start, width in faults:
    # The emulator's fault clock starts at TSTART / START, a few seconds
    # before the recorder's clock (which waits for both devices).
    lo, hi = start - 8, start + width + 10
    if kind == "flood":
        want = lambda e: e[2] == "dropped_datagrams" and "wrong hmac" in e[3]
    elif kind == "replay":
        want = lambda e: e[2] == "dropped_datagrams" and "seq not above" in e[3]
    elif kind == "board:nak":
        want = lambda e: e[1] == "encoders" and e[2] == "warning"
    elif kind == "aurora:crc":
        want = lambda e: e[1] == "tracker"
    else:
        want = lambda e: e[2] == "gap_start"
    marked[f"{kind}@{start}"] = any(lo <= e[0] <= hi and want(e) for e in ev)
windows = [(s - 8, s + w + 10) for _, s, w in faults]
gaps_outside = [e for e in ev if e[2] in ("gap_start", "gap_end") and not any(lo <= e[0] <= hi for lo, hi in windows)]
errors = subprocess.run([binary, "errors", log], capture_output=True, text=True)
rss = [r for _, r in memory]
half = len(rss) // 2
print(json.dumps({
    "minutes": minutes,
    "faults": len(faults),
    "marked": marked,
    "gaps_outside_fault_windows": [list(map(str, g)) for g in gaps_outside],
    "sent": sent,
    "commanded_distal_max": commanded_distal_max,
    "forged_value": FORGED_DISTAL,
    # The datagram later replayed was taken once (the proximal moved then)...
    "replayed_datagram_was_taken_once": proximal_max > 1e-3,
    # ...and never again.
    "proximal_moved_after_start": max(proximal_after_start, default=0.0) > 1e-9,
    "memory_kib": memory,
    "rss_first_half_max_kib": max(rss[:half]) if half else None,
    "rss_second_half_max_kib": max(rss[half:]) if rss else None,
    "record_exit": rec.returncode,
    "record_stderr_tail": "".join(err_lines[-6:]),
    "errors_exit": errors.returncode,
    "errors_head": errors.stdout[:400],
    "log_mib": round(os.path.getsize(log) / 2**20, 1),
}))
