#!/usr/bin/env python3
"""A training run kept under repeated faults, then checked (docs/TRUST.md §4).

One run of `learner train` with 2 local worker processes and 1 remote worker
(`sim-worker join`, reaching the learner through a TCP relay of this script's
over loopback, so the link can be cut) while, at random moments, this script

- kills a local worker with SIGKILL (the learner restarts it),
- kills the remote worker with SIGKILL (started again 2 s later, as a
  supervisor would),
- cuts the link: the relay closes every connection and refuses new ones for
  15 s (both sides see the socket close; the worker joins again after),
- sends the learner SIGTERM, waits for its exit and starts it again with
  `--resume`,

each `--each` times in a shuffled order, spread over `--minutes`. Then the run
is left to finish and checked:

1. it completed: the last learner exited 0 at the step budget, every SIGTERM
   gave exit 0 with no error line;
2. every accepted rollout was trained exactly once: the checkpoint's counters
   say accepted = trained = updates x workers, and metrics.jsonl holds each
   update 1..N once;
3. resident memory and open files of the learner, the local workers and the
   remote worker do not grow from the first quarter of the soak to the last
   (medians of samples every 2 s);
4. nothing of the run is left: no new entry in /dev/shm or /tmp/iceoryx2, no
   process of the run (learners, local and remote workers) alive.

Writes samples.csv, faults.csv, soak.json, soak.md and soak.svg (memory and
open files over time, the faults marked) into --out, prints the
table and exits 1 if a check failed. Needs the release build with the
learner's `remote` feature (built first unless --no-build). Linux only
(/proc). Not part of `cargo test`: it runs for --minutes.
"""

import argparse
import csv
import json
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LEARNER = ROOT / "target/release/learner"
WORKER = ROOT / "target/release/sim-worker"
KINDS = ("kill_local", "kill_remote", "cut_link", "sigterm")
CUT_SECONDS = 15.0
WORKERS = 3  # 2 local + 1 remote


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Relay:
    """A TCP relay 127.0.0.1:port -> 127.0.0.1:target that can be cut."""

    def __init__(self, target):
        self.target = target
        self.server = socket.socket()
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(16)
        self.port = self.server.getsockname()[1]
        self.lock = threading.Lock()
        self.pairs = []
        self.refuse_until = 0.0
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        while True:
            try:
                client, _ = self.server.accept()
            except OSError:
                return
            if time.monotonic() < self.refuse_until:
                client.close()
                continue
            try:
                upstream = socket.create_connection(("127.0.0.1", self.target))
            except OSError:
                client.close()
                continue
            with self.lock:
                self.pairs.append((client, upstream))
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(src, dst):
        try:
            while True:
                data = src.recv(1 << 16)
                if not data:
                    break
                dst.sendall(data)
        except OSError:
            pass
        for s in (src, dst):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def cut(self, seconds):
        """Closes every relayed connection and refuses new ones for `seconds`."""
        self.refuse_until = time.monotonic() + seconds
        with self.lock:
            pairs, self.pairs = self.pairs, []
        for pair in pairs:
            for s in pair:
                try:
                    s.shutdown(socket.SHUT_RDWR)
                    s.close()
                except OSError:
                    pass


def proc_stat(pid):
    """(resident memory [kB], open files) of `pid`, or None once it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            rss = next(int(l.split()[1]) for l in f if l.startswith("VmRSS:"))
        return rss, len(os.listdir(f"/proc/{pid}/fd"))
    except (OSError, StopIteration):
        return None


def children(pid, name="sim-worker"):
    try:
        out = subprocess.run(["pgrep", "-P", str(pid), "-x", name], capture_output=True, text=True)
    except OSError:
        return []
    return [int(p) for p in out.stdout.split()]


def leftovers():
    """Entries of /dev/shm and the tree under /tmp/iceoryx2."""
    found = {f"/dev/shm/{n}" for n in os.listdir("/dev/shm")}
    for base, dirs, files in os.walk("/tmp/iceoryx2"):
        found.update(os.path.join(base, n) for n in dirs + files)
    return found


class Soak:
    def __init__(self, a):
        self.a = a
        self.out = Path(a.out).resolve()
        self.run_dir = self.out / "run"
        self.port = free_port()
        self.relay = Relay(self.port)
        self.t0 = time.monotonic()
        self.learner = None
        self.remote = None
        self.remote_wanted = True
        self.lock = threading.Lock()
        self.samples = []
        self.faults = []
        self.sigterm_exits = []
        self.done = threading.Event()
        self.started = set()  # every pid of the run: learners, local and remote workers

    def now(self):
        return time.monotonic() - self.t0

    def log(self, msg):
        print(f"[{self.now():7.1f} s] {msg}", flush=True)

    def write_config(self):
        """The run's config: --config with ppo.envs made a multiple of the 3
        workers (the paper's 8 become 9)."""
        base = (ROOT / self.a.config).resolve()
        envs = -(-self.a.envs // WORKERS) * WORKERS
        path = self.out / "soak.toml"
        path.write_text(f'extends = "{base}"\n\n[ppo]\nenvs = {envs}\n')
        self.config = str(path)
        return envs

    def start_learner(self, resume):
        cmd = [
            str(LEARNER), "train", "--config", self.config, "--run-dir", str(self.run_dir),
            "--steps", str(self.a.steps), "--seed", str(self.a.train_seed), "--workers", "2",
            "--listen", f"tcp/127.0.0.1:{self.port}", "--remote-workers", "1",
        ] + (["--resume"] if resume else [])
        log = open(self.out / "learner.log", "a")
        log.write(f"\n=== {' '.join(cmd)}\n")
        log.flush()
        self.learner = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
        self.started.add(self.learner.pid)
        self.log(f"learner started (pid {self.learner.pid}{', --resume' if resume else ''})")

    def start_remote(self):
        cmd = [str(WORKER), "join", "--connect", f"tcp/127.0.0.1:{self.relay.port}", "--timeout", "900"]
        log = open(self.out / "remote.log", "a")
        self.remote = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
        self.started.add(self.remote.pid)
        self.log(f"remote worker started (pid {self.remote.pid})")

    def supervise_remote(self):
        """Starts the remote worker again whenever it exits before the run is over."""
        while not self.done.is_set():
            with self.lock:
                if self.remote_wanted and self.remote.poll() is not None:
                    self.log(f"remote worker exited ({self.remote.returncode}); starting another")
                    self.start_remote()
            time.sleep(0.5)

    def sample(self):
        with open(self.out / "samples.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t_s", "role", "pid", "rss_kb", "fds"])
            while not self.done.is_set():
                t = self.now()
                with self.lock:
                    procs = []
                    if self.learner and self.learner.poll() is None:
                        procs.append(("learner", self.learner.pid))
                        procs += [("local", p) for p in children(self.learner.pid)]
                    if self.remote and self.remote.poll() is None:
                        procs.append(("remote", self.remote.pid))
                self.started.update(pid for _, pid in procs)
                for role, pid in procs:
                    s = proc_stat(pid)
                    if s:
                        self.samples.append((t, role, pid, *s))
                        w.writerow([f"{t:.1f}", role, pid, *s])
                f.flush()
                time.sleep(2.0)

    def inject(self, kind):
        detail = ""
        if kind == "kill_local":
            local = children(self.learner.pid)
            if local:
                victim = random.choice(local)
                os.kill(victim, signal.SIGKILL)
                detail = f"pid {victim}"
        elif kind == "kill_remote":
            with self.lock:
                self.remote_wanted = False
                victim = self.remote.pid
                self.remote.kill()
                self.remote.wait()
            detail = f"pid {victim}"
            time.sleep(2.0)
            with self.lock:
                self.remote_wanted = True
        elif kind == "cut_link":
            self.relay.cut(CUT_SECONDS)
            detail = f"{CUT_SECONDS:.0f} s"
        elif kind == "sigterm":
            self.learner.send_signal(signal.SIGTERM)
            try:
                code = self.learner.wait(timeout=300)
            except subprocess.TimeoutExpired:
                self.learner.kill()
                code = "hung (killed)"
            update = checkpoint_update(self.run_dir)
            self.sigterm_exits.append(code)
            detail = f"exit {code}, checkpoint at update {update}"
            if code == 0 and update == self.a.steps_updates:
                detail += " (the run had ended)"
                return kind, detail, True
            self.start_learner(resume=True)
        self.faults.append((self.now(), kind, detail))
        self.log(f"{kind}: {detail}")
        return kind, detail, False

    def run(self):
        self.out.mkdir(parents=True, exist_ok=True)
        if self.run_dir.exists():
            sys.exit(f"{self.run_dir} exists: pick another --out")
        self.write_config()
        before = leftovers()
        schedule = [k for k in KINDS for _ in range(self.a.each)]
        random.shuffle(schedule)
        gap = self.a.minutes * 60.0 / (len(schedule) + 1)
        self.start_learner(resume=False)
        self.start_remote()
        threads = [threading.Thread(target=f, daemon=True) for f in (self.sample, self.supervise_remote)]
        for t in threads:
            t.start()
        ended = False
        for kind in schedule:
            deadline = time.monotonic() + random.uniform(0.5, 1.5) * gap
            while time.monotonic() < deadline and self.learner.poll() is None:
                time.sleep(0.2)
            if self.learner.poll() is not None:
                ended = True
                break
            _, _, ended = self.inject(kind)
            if ended:
                break
        fault_phase = self.now()
        self.log(f"faults done ({len(self.faults)}); waiting for the run to finish")
        final = self.learner.wait()
        with self.lock:
            self.remote_wanted = False
        try:
            remote_exit = self.remote.wait(timeout=120)
        except subprocess.TimeoutExpired:
            self.remote.kill()
            remote_exit = "hung (killed)"
        self.done.set()
        for t in threads:
            t.join()
        time.sleep(1.0)
        after = leftovers()
        stray = [pid for pid in sorted(self.started) if proc_stat(pid) is not None]
        return self.check(final, remote_exit, fault_phase, sorted(after - before), stray)

    def check(self, final, remote_exit, fault_phase, left, stray):
        a = self.a
        ckpt = json.loads((self.run_dir / "checkpoint.json").read_text())
        c, updates = ckpt["train"]["counters"], ckpt["updates"]
        lines = [json.loads(l) for l in (self.run_dir / "metrics.jsonl").read_text().splitlines()]
        logged = [l["update"] for l in lines]
        errors = [l for l in (self.out / "learner.log").read_text().splitlines() if l.startswith("error")]
        checks = {
            "completed": final == 0 and ckpt["env_steps"] >= a.steps and remote_exit == 0,
            "every SIGTERM a clean stop": all(x == 0 for x in self.sigterm_exits) and not errors,
            "accepted = trained = updates x workers": c["accepted"] == c["trained"] == WORKERS * updates,
            "metrics hold each update once": logged == list(range(1, updates + 1)),
            "nothing left in /dev/shm, /tmp/iceoryx2": not left and not stray,
        }
        quarters = {}
        if self.samples:
            end = max(s[0] for s in self.samples)
            for role in ("learner", "local", "remote"):
                first = [s for s in self.samples if s[1] == role and s[0] <= end / 4]
                last = [s for s in self.samples if s[1] == role and s[0] >= 3 * end / 4]
                if first and last:
                    q = {
                        "rss_mb": [statistics.median(s[3] for s in x) / 1024 for x in (first, last)],
                        "fds": [statistics.median(s[4] for s in x) for x in (first, last)],
                    }
                    quarters[role] = q
            checks["memory and open files flat"] = bool(quarters) and all(
                q["rss_mb"][1] <= 1.10 * q["rss_mb"][0] + 8 and q["fds"][1] <= q["fds"][0] + 4
                for q in quarters.values()
            )
        counts = {k: sum(1 for f in self.faults if f[1] == k) for k in KINDS}
        summary = {
            "command": " ".join(sys.argv),
            "config": a.config, "config_used": self.config, "steps": a.steps, "train_seed": a.train_seed, "fault_seed": a.seed,
            "wall_s": round(self.now(), 1), "fault_phase_s": round(fault_phase, 1),
            "faults": counts, "fault_log": self.faults, "sigterm_exits": self.sigterm_exits,
            "final_exit": final, "remote_exit": remote_exit,
            "updates": updates, "env_steps": ckpt["env_steps"], "counters": c,
            "quarters": quarters, "left": left, "stray_processes": stray, "error_lines": errors,
            "checks": checks,
        }
        (self.out / "soak.json").write_text(json.dumps(summary, indent=1))
        with open(self.out / "faults.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t_s", "fault", "detail"])
            w.writerows((f"{t:.1f}", k, d) for t, k, d in self.faults)
        md = [
            f"soak: `{summary['command']}`",
            "",
            f"{summary['wall_s']:.0f} s wall ({fault_phase:.0f} s of faults), {updates} updates, "
            f"{ckpt['env_steps']} env steps; faults: "
            + ", ".join(f"{k} x{n}" for k, n in counts.items()),
            f"counters: accepted {c['accepted']}, trained {c['trained']}, duplicate {c['duplicate']}, "
            f"stale {c['stale']}, invalid {c['invalid']}, restarts {c['restarts']}, "
            f"remote_lost {c['remote_lost']}",
            "",
            "| process | RSS first quarter [MB] | RSS last quarter [MB] | open files first | open files last |",
            "|---|---|---|---|---|",
        ]
        for role, q in quarters.items():
            md.append(
                f"| {role} | {q['rss_mb'][0]:.1f} | {q['rss_mb'][1]:.1f} | {q['fds'][0]:g} | {q['fds'][1]:g} |"
            )
        md += ["", "| check | result |", "|---|---|"]
        md += [f"| {k} | {'pass' if v else 'FAIL'} |" for k, v in checks.items()]
        (self.out / "soak.md").write_text("\n".join(md) + "\n")
        plot(self.out)
        print("\n".join(md))
        return all(checks.values())


def plot(out):
    """soak.svg in `out`: resident memory and open files of each role over
    the soak (samples.csv), the faults (faults.csv) as marked lines."""
    samples = list(csv.DictReader(open(out / "samples.csv")))
    faults = list(csv.DictReader(open(out / "faults.csv")))
    if not samples:
        return
    w, h, left, right, gap = 900, 520, 70, 150, 40
    panel = (h - 3 * gap) / 2
    t_end = max(float(r["t_s"]) for r in samples) or 1.0
    colors = {"learner": "#1f77b4", "local": "#2ca02c", "remote": "#d62728"}
    marks = {"kill_local": "#2ca02c", "kill_remote": "#d62728", "cut_link": "#9467bd", "sigterm": "#7f7f7f"}
    svg = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">',
           f'<rect width="{w}" height="{h}" fill="white"/>']
    x = lambda t: left + (w - left - right) * t / t_end
    for k, (key, label) in enumerate((("rss_kb", "resident memory [MB]"), ("fds", "open files"))):
        top = gap + k * (panel + gap)
        scale = 1024.0 if key == "rss_kb" else 1.0
        vmax = max(float(r[key]) / scale for r in samples) * 1.1
        y = lambda v: top + panel * (1 - v / vmax)
        svg.append(f'<rect x="{left}" y="{top}" width="{w - left - right}" height="{panel}" fill="none" stroke="black"/>')
        svg.append(f'<text x="{left}" y="{top - 8}">{label}</text>')
        for frac in (0, 0.5, 1):
            v = vmax * frac
            svg.append(f'<text x="{left - 6}" y="{y(v) + 4}" text-anchor="end">{v:.0f}</text>')
        for f in faults:
            t = float(f["t_s"])
            svg.append(f'<line x1="{x(t):.1f}" x2="{x(t):.1f}" y1="{top}" y2="{top + panel}" stroke="{marks.get(f["fault"], "black")}" stroke-dasharray="4,3"/>')
        # One line per process: the pids of a role in the order they ran.
        lines = {}
        for r in samples:
            lines.setdefault((r["role"], r["pid"]), []).append((float(r["t_s"]), float(r[key]) / scale))
        for (role, _), pts in lines.items():
            d = " ".join(f"{x(t):.1f},{y(v):.1f}" for t, v in pts)
            svg.append(f'<polyline points="{d}" fill="none" stroke="{colors[role]}" stroke-width="1.5"/>')
    svg.append(f'<text x="{left + (w - left - right) / 2}" y="{h - 8}" text-anchor="middle">time [s] (0 to {t_end:.0f})</text>')
    legend = list(colors.items()) + [(f"{k} (dashed)", c) for k, c in marks.items()]
    for k, (name, c) in enumerate(legend):
        yy = gap + 14 * k
        svg.append(f'<line x1="{w - right + 10}" x2="{w - right + 30}" y1="{yy}" y2="{yy}" stroke="{c}" stroke-width="2"/>')
        svg.append(f'<text x="{w - right + 35}" y="{yy + 4}">{name}</text>')
    svg.append("</svg>")
    (out / "soak.svg").write_text("\n".join(svg) + "\n")


def checkpoint_update(run_dir):
    try:
        return json.loads((run_dir / "checkpoint.json").read_text())["updates"]
    except (OSError, ValueError, KeyError):
        return None


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=20.0, help="how long faults are injected")
    p.add_argument("--each", type=int, default=3, help="how many times each fault is injected")
    p.add_argument("--steps", type=int, default=10_000_000, help="the run's env step budget")
    p.add_argument("--config", default="configs/paper.toml")
    p.add_argument("--seed", type=int, default=0, help="the fault schedule's seed")
    p.add_argument("--train-seed", type=int, default=0, help="the run's seed")
    p.add_argument("--out", default=f"runs/soak-{time.strftime('%Y%m%d-%H%M%S')}")
    p.add_argument("--no-build", action="store_true", help="use the release binaries as they are")
    p.add_argument("--plot", metavar="DIR", help="only draw DIR/soak.svg from an earlier soak's files")
    a = p.parse_args()
    if a.plot:
        plot(Path(a.plot))
        return
    random.seed(a.seed)
    if not a.no_build:
        subprocess.run(
            ["cargo", "build", "--release", "-p", "learner", "--features", "remote", "-p", "sim-worker"],
            cwd=ROOT, check=True,
        )
    cfg = (ROOT / a.config).read_text()
    n_steps = envs = None
    for line in cfg.splitlines():
        k, _, v = line.partition("=")
        if k.strip() == "n_steps":
            n_steps = int(v.split("#")[0])
        if k.strip() == "envs":
            envs = int(v.split("#")[0])
    a.envs = envs
    a.steps_updates = -(-a.steps // (n_steps * (-(-envs // WORKERS) * WORKERS)))
    sys.exit(0 if Soak(a).run() else 1)


if __name__ == "__main__":
    main()
