"""Resident memory of one command over time, beside its log: where a run's peak RSS sits.

`/usr/bin/time`'s maximum RSS says how much, not when. This samples `/proc/PID/status` (VmRSS,
RssAnon, RssFile) every `--every` seconds while the command runs, timestamps each line the
command writes to stderr, and reports the peak with the last log line before it, so a peak can
be put on a stage (vop's `-v` log ends every stage with "stage NAME: … in T s").

    .venv/bin/python -m eval.memory_timeline --out timeline.json -- vop -v pairs DIR --out p.txt

The JSON holds the samples (seconds, MiB) and the log lines; the summary goes to stdout.
"""

import argparse
import json
import subprocess
import sys
import threading
import time


def status_mib(pid):
    """VmRSS, RssAnon and RssFile of `pid` in MiB, or None once it is gone."""
    out = {}
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                key, _, rest = line.partition(":")
                if key in ("VmRSS", "RssAnon", "RssFile"):
                    out[key] = int(rest.split()[0]) / 1024
    except (FileNotFoundError, ProcessLookupError):
        return None
    return out if "VmRSS" in out else None


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--every", type=float, default=0.05, help="seconds between samples")
    p.add_argument("--out", required=True, help="JSON of the samples and the log")
    p.add_argument("cmd", nargs=argparse.REMAINDER, help="the command, after --")
    a = p.parse_args()
    cmd = a.cmd[1:] if a.cmd[:1] == ["--"] else a.cmd
    if not cmd:
        p.error("no command given")
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    log = []

    def read():
        for line in proc.stderr:
            log.append((round(time.monotonic() - t0, 3), line.rstrip("\n")))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    samples = []
    while proc.poll() is None:
        s = status_mib(proc.pid)
        if s is not None:
            samples.append((round(time.monotonic() - t0, 3), s["VmRSS"], s.get("RssAnon", 0.0),
                            s.get("RssFile", 0.0)))
        time.sleep(a.every)
    reader.join()
    if not samples:
        sys.exit(f"no samples: the command ended in under {a.every} s (exit {proc.returncode})")
    peak = max(samples, key=lambda s: s[1])
    before = [line for t, line in log if t <= peak[0]]
    summary = {
        "exit": proc.returncode,
        "wall_s": round(time.monotonic() - t0, 2),
        "peak_rss_mib": round(peak[1], 1),
        "peak_anon_mib": round(peak[2], 1),
        "peak_file_mib": round(peak[3], 1),
        "peak_at_s": peak[0],
        "last_log_before_peak": before[-1] if before else None,
    }
    with open(a.out, "w") as f:
        json.dump({"cmd": cmd, "summary": summary, "samples": samples, "log": log}, f)
    print(json.dumps(summary, indent=1, ensure_ascii=False))
    sys.exit(proc.returncode)


if __name__ == "__main__":
    main()
