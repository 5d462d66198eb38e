"""Side-by-side benchmark: ``amr-ray bench`` vs the plain eager-PyTorch DDPG vs the raw simulator.

    python benchmarks/compare.py                      # default envs, 3000 steps each
    python benchmarks/compare.py --envs Reacher-v5,Ant-v5 --steps 5000 --json
    python benchmarks/compare.py --skip-ours          # only the plain torch side (and raw)
    python benchmarks/compare.py --ours-cmd "python -m amr_ray"

The raw column is the limit: the same env stepped with random actions drawn ahead of time,
no learning (``raw_simulator.py``), in the same run and on the same core as the two learners,
so that each learner's share of it (``ours/raw``, ``plain/raw``) is printed per environment
rather than computed by hand from figures taken at other times (the share depends on the
host and on its load, so it is only comparable within one run).

Every measurement is a separate subprocess, run one after the other (never two at once), the
sides round-robin (raw, ours, plain, then again ``--repeats`` times), and each ratio is the
median over rounds of that round's ratio: the host's pace can drift between minutes, and a
round's runs share theirs. Each subprocess is pinned to one core with ``taskset -c CPU``
when taskset exists, with OMP/MKL threads set to 1.
compare.py measures each child's wall time itself (``time.perf_counter`` around the process,
so interpreter start and imports are included) and its peak RSS (``os.wait4`` rusage, i.e.
the kernel's ru_maxrss of that child, the same way for both sides).

Per environment it reports the children's self-reported steady-state ``steps_per_s`` and
``warmup_s``; plus one whole-run line: a full ``--whole-run-steps`` (10,000) run on
``--whole-run-env`` (Reacher-v5), process start to end, as seen from here.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
DEFAULT_ENVS = "Reacher-v5,Swimmer-v5,HalfCheetah-v5,Ant-v5"


def default_ours_cmd() -> str:
    exe = shutil.which("amr-ray")
    return shlex.quote(exe) if exe else f"{shlex.quote(sys.executable)} -m amr_ray"


def default_plain_cmd() -> str:
    return f"{shlex.quote(sys.executable)} {shlex.quote(str(HERE / 'plain_torch_ddpg.py'))}"


def default_raw_cmd() -> str:
    return f"{shlex.quote(sys.executable)} {shlex.quote(str(HERE / 'raw_simulator.py'))}"


def run_child(cmd: list[str], timeout: float, workdir: Path) -> dict:
    """Run ``cmd`` to completion; return wall time, peak RSS, exit code and the parsed JSON.

    ``os.wait4`` is used instead of ``Popen.wait`` so that the child's own rusage (ru_maxrss)
    is available, independent of what the child reports about itself.
    """
    env = dict(os.environ)
    env.update(
        OMP_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
        OPENBLAS_NUM_THREADS="1",
        PYTHONUNBUFFERED="1",
        # So that `python -m amr_ray` works from the scratch directory without an install.
        PYTHONPATH=os.pathsep.join(x for x in (str(REPO), os.environ.get("PYTHONPATH", "")) if x),
    )
    out: dict = {"cmd": shlex.join(cmd)}
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=workdir
    )
    chunks: dict[str, str] = {}

    def drain(name: str, stream) -> None:
        chunks[name] = stream.read()

    readers = [
        threading.Thread(target=drain, args=("stdout", proc.stdout), daemon=True),
        threading.Thread(target=drain, args=("stderr", proc.stderr), daemon=True),
    ]
    for r in readers:
        r.start()
    timed_out = threading.Event()

    def kill() -> None:
        timed_out.set()
        proc.kill()

    timer = threading.Timer(timeout, kill)
    timer.start()
    try:
        _, status, rusage = os.wait4(proc.pid, 0)
    finally:
        timer.cancel()
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    for r in readers:
        r.join()
    stdout, stderr = chunks.get("stdout", ""), chunks.get("stderr", "")

    out.update(
        returncode=proc.returncode,
        wall_s=round(wall, 3),
        peak_rss_mb_wait4=round(rusage.ru_maxrss / 1024, 1),
        cpu_s=round(rusage.ru_utime + rusage.ru_stime, 3),
    )
    report = None
    # The last line of stdout that parses as a JSON object is the child's report (the child
    # may log other lines before it).
    for line in reversed(stdout.strip().splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                report = json.loads(line)
                break
            except json.JSONDecodeError:
                continue
    out["report"] = report
    if timed_out.is_set():
        out["error"] = f"timed out after {timeout:.0f}s"
    elif proc.returncode != 0 or report is None:
        tail = (stderr.strip().splitlines() or stdout.strip().splitlines() or ["(no output)"])[-1]
        out["error"] = f"exit {proc.returncode}: {tail[:300]}"
    return out


def summarize(runs: list[dict]) -> dict:
    """Median over repeats of the numbers the table shows."""
    ok = [r for r in runs if "error" not in r]

    def med(values):
        values = [v for v in values if isinstance(v, int | float)]
        return round(statistics.median(values), 3) if values else None

    summary = {
        "ok": bool(ok) and len(ok) == len(runs),
        "runs": runs,
        "steps_per_s": med(r["report"].get("steps_per_s") for r in ok),
        "warmup_s": med(r["report"].get("warmup_s") for r in ok),
        "peak_rss_mb": med(r["peak_rss_mb_wait4"] for r in ok),
        "peak_rss_mb_self": med(r["report"].get("peak_rss_mb") for r in ok),
        "wall_s": med(r["wall_s"] for r in ok),
    }
    if not ok and runs:
        summary["error"] = runs[-1].get("error")
    return summary


def ratio(a, b):
    if isinstance(a, int | float) and isinstance(b, int | float) and b > 0:
        return round(a / b, 3)
    return None


def round_ratio(a: dict, b: dict):
    """The median over rounds of a's steps/s over b's in the same round (`bench` runs the
    sides round-robin): on a host whose pace drifts, a ratio of two medians can pair a fast
    minute of one side with a slow minute of the other; a round's two runs share theirs."""
    values = [
        x["report"]["steps_per_s"] / y["report"]["steps_per_s"]
        for x, y in zip(a.get("runs", []), b.get("runs", []), strict=False)
        if "error" not in x
        and "error" not in y
        and isinstance(x["report"].get("steps_per_s"), int | float)
        and isinstance(y["report"].get("steps_per_s"), int | float)
        and y["report"]["steps_per_s"] > 0
    ]
    return round(statistics.median(values), 3) if values else None


def fmt(v, spec: str = ".1f", suffix: str = "") -> str:
    return "n/a" if v is None else f"{v:{spec}}{suffix}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description="amr-ray bench vs plain torch DDPG vs the raw simulator, one core each"
    )
    p.add_argument("--envs", default=DEFAULT_ENVS, help=f"comma-separated (default {DEFAULT_ENVS})")
    p.add_argument("--steps", type=int, default=3000, help="env steps per table run")
    p.add_argument("--repeats", type=int, default=1, help="runs per cell; the median is shown")
    p.add_argument("--whole-run-env", default="Reacher-v5")
    p.add_argument("--whole-run-steps", type=int, default=10_000)
    p.add_argument("--skip-whole-run", action="store_true")
    p.add_argument(
        "--ours-cmd",
        default=None,
        help="command prefix for our side; 'bench --env E --steps N --json' is appended "
        "(default: amr-ray on PATH, else python -m amr_ray)",
    )
    p.add_argument("--plain-cmd", default=None, help="command prefix for the plain torch side")
    p.add_argument("--skip-ours", action="store_true", help="run the plain torch side only")
    p.add_argument("--skip-plain", action="store_true", help="skip the plain torch side")
    p.add_argument(
        "--raw-cmd",
        default=None,
        help="command prefix for the raw simulator (default: python benchmarks/raw_simulator.py)",
    )
    p.add_argument("--skip-raw", action="store_true", help="skip the raw simulator column")
    p.add_argument("--cpu", default="0", help="core for taskset -c (default 0); '' disables")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds per subprocess")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--workdir", default=None, help="cwd of the children (default: a temp dir)")
    args = p.parse_args(argv)

    # Children run in a scratch directory: MuJoCo appends warnings to ./MUJOCO_LOG.TXT.
    workdir = Path(args.workdir or tempfile.mkdtemp(prefix="amr-bench-"))
    workdir.mkdir(parents=True, exist_ok=True)
    envs = [e.strip() for e in args.envs.split(",") if e.strip()]
    pin = ["taskset", "-c", args.cpu] if args.cpu and shutil.which("taskset") else []
    sides = {
        "ours": None if args.skip_ours else shlex.split(args.ours_cmd or default_ours_cmd()),
        "plain": None if args.skip_plain else shlex.split(args.plain_cmd or default_plain_cmd()),
        "raw": None if args.skip_raw else shlex.split(args.raw_cmd or default_raw_cmd()),
    }

    def command(side: str, env_id: str, steps: int) -> list[str]:
        tail = ["--env", env_id, "--steps", str(steps), "--json"]
        return [*pin, *sides[side], *(["bench"] if side == "ours" else []), *tail]

    def bench(which: tuple[str, ...], env_id: str, steps: int) -> dict[str, dict]:
        """Each side of `which` `repeats` times, round-robin (raw, ours, plain, raw, ...): a
        round's runs are minutes apart at most, so a change in the host's pace (this VM's
        moves by 2x from minute to minute) falls on a round's sides alike, not on one side."""
        runs: dict[str, list[dict]] = {side: [] for side in which if sides[side] is not None}
        for i in range(args.repeats):
            for side in runs:
                if not args.json:
                    print(f"# {side:5s} {env_id} {steps} steps (run {i + 1})", file=sys.stderr)
                runs[side].append(run_child(command(side, env_id, steps), args.timeout, workdir))
        return {
            side: summarize(runs[side])
            if side in runs
            else {"ok": False, "skipped": True, "runs": []}
            for side in which
        }

    rows = []
    for env_id in envs:
        got = bench(("raw", "ours", "plain"), env_id, args.steps)
        raw, ours, plain = got["raw"], got["ours"], got["plain"]
        rows.append(
            {
                "env": env_id,
                "steps": args.steps,
                "raw": raw,
                "ours": ours,
                "plain": plain,
                # medians over the rounds of each round's ratio (round_ratio says why)
                "steps_per_s_ratio": round_ratio(ours, plain),
                # the learners' shares of the raw simulator's rate, measured in this run
                "ours_share_of_raw": round_ratio(ours, raw),
                "plain_share_of_raw": round_ratio(plain, raw),
            }
        )

    whole = None
    if not args.skip_whole_run:
        got = bench(("ours", "plain"), args.whole_run_env, args.whole_run_steps)
        ours, plain = got["ours"], got["plain"]
        whole = {
            "env": args.whole_run_env,
            "steps": args.whole_run_steps,
            "ours_wall_s": ours.get("wall_s"),
            "plain_wall_s": plain.get("wall_s"),
            # > 1 means ours finishes the whole run faster.
            "speedup": ratio(plain.get("wall_s"), ours.get("wall_s")),
            "ours": ours,
            "plain": plain,
        }

    result = {
        "pinning": shlex.join(pin) if pin else None,
        "repeats": args.repeats,
        "python": sys.version.split()[0],
        "workdir": str(workdir),
        "rows": rows,
        "whole_run": whole,
    }
    if not args.workdir:
        shutil.rmtree(workdir, ignore_errors=True)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print_table(result)

    failed = [
        s
        for r in [*rows, *([whole] if whole else [])]
        for s in (r.get("raw"), r["ours"], r["plain"])
        if s is not None and not s.get("skipped") and not s["ok"]
    ]
    return 1 if failed else 0


def print_table(result: dict) -> None:
    head = (
        f"{'env':16s} {'steps':>6s} | {'steps/s raw':>11s} {'ours':>8s} {'plain':>8s} | "
        f"{'ours/raw':>8s} {'plain/raw':>9s} {'ours/plain':>10s} | "
        f"{'warmup_s ours':>13s} {'plain':>6s} | {'RSS MB ours':>11s} {'plain':>6s}"
    )
    print(
        f"one core: {result['pinning'] or 'not pinned (no taskset)'}, threads=1, "
        f"median of {result['repeats']} run(s), round-robin; ratios: median of each round's"
    )
    print(head)
    print("-" * len(head))
    for r in result["rows"]:
        o, p, raw = r["ours"], r["plain"], r["raw"]
        share = {
            k: None if r[k] is None else 100 * r[k]
            for k in ("ours_share_of_raw", "plain_share_of_raw")
        }
        print(
            f"{r['env']:16s} {r['steps']:>6d} | {fmt(raw.get('steps_per_s')):>11s} "
            f"{fmt(o.get('steps_per_s')):>8s} {fmt(p.get('steps_per_s')):>8s} | "
            f"{fmt(share['ours_share_of_raw'], '.0f', '%'):>8s} "
            f"{fmt(share['plain_share_of_raw'], '.0f', '%'):>9s} "
            f"{fmt(r['steps_per_s_ratio'], '.2f', 'x'):>10s} | "
            f"{fmt(o.get('warmup_s'), '.2f'):>13s} {fmt(p.get('warmup_s'), '.2f'):>6s} | "
            f"{fmt(o.get('peak_rss_mb'), '.0f'):>11s} {fmt(p.get('peak_rss_mb'), '.0f'):>6s}"
        )
    w = result["whole_run"]
    if w:
        print(
            f"whole run {w['env']} {w['steps']} steps, process start to end: "
            f"ours {fmt(w['ours_wall_s'], '.2f', ' s')}, "
            f"plain {fmt(w['plain_wall_s'], '.2f', ' s')}, "
            f"speedup {fmt(w['speedup'], '.2f', 'x')}"
        )
    for r in [*result["rows"], *([w] if w else [])]:
        for side in ("raw", "ours", "plain"):
            s = r.get(side)
            if s is not None and not s.get("skipped") and not s["ok"]:
                err = s.get("error") or next(
                    (x["error"] for x in s["runs"] if "error" in x), "failed"
                )
                print(f"! {side} {r['env']}: {err}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
