"""The generalisation suite's driver (run it through run.sh, which sets everything up).

grid: for each (photo, size, layout, seed) it runs RLVC and V-API with the examples' settings,
changing only the photo, the layout and the seed (examples/visual-gridworld-small.toml and
examples/vapi-visual-gridworld.toml up to 20 cells, the -large ones beyond), and the pixel-FQI
baseline (pixel_fqi.py) on the views `vcp render --views` writes for the same task. One row per
(photo, size, layout), totals last.

navigation: examples/navigation.toml and examples/vapi-navigation.toml (and with --learners rljc
examples/continuous-navigation.toml, the same world with a continuous heading) with only the
photo and the seed changed. One row per (photo, seed), totals last.

Every run's figures go to RESULTS/results.tsv as they come, the table to RESULTS/table.txt.
"""

import argparse
import csv
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import photos as photo_sources

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
EXAMPLES = REPO / "examples"
LAYOUTS = HERE / "layouts"
# The examples' own layouts, and which examples' settings a layout of one's own gets.
PRESETS = {"small": 16, "large": 47}
SMALL_EXAMPLE_MAX_CELLS = 20
GRID_EXAMPLES = {
    "small": {"rlvc": "visual-gridworld-small.toml", "vapi": "vapi-visual-gridworld.toml"},
    "large": {"rlvc": "visual-gridworld-large.toml", "vapi": "vapi-visual-gridworld-large.toml"},
}
NAVIGATION_EXAMPLES = {"rlvc": "navigation.toml", "vapi": "vapi-navigation.toml",
                       "rljc": "continuous-navigation.toml"}
# A navigation run passes at >= 95 % success and at most this ratio of steps to the optimum
# (RLJC's optimum is the straight line, the others' the four moves).
NAVIGATION_RATIO_GOALS = {"rlvc": 1.2, "vapi": 1.2, "rljc": 1.15}
NAVIGATION_PHOTOS = ["kite", "path", "bythewater", "fallenleaf", "raccoon", "colorfulcups"]
SIZES = {"own": "{name}.png", "512": "{name}-512.png"}
FIELDS = ["mode", "photo", "size", "layout", "cells", "seed", "learner", "status",
          "cells_optimal", "cells_judged", "success_rate", "steps_ratio", "interactions",
          "selection_steps", "env_steps", "wall_s", "peak_mib"]


def layouts():
    """Every layout by name: the presets (text None) and the files in layouts/."""
    found = {name: (None, cells) for name, cells in PRESETS.items()}
    for path in sorted(LAYOUTS.glob("*.txt")):
        text = path.read_text()
        found[path.stem] = (text, sum(text.count(c) for c in ".SG"))
    return found


def job_text(example, seed, photo, layout=None, interactions=None):
    """The example's job file with only its seed, photo, (given a text) layout and (given a
    count) interaction budget replaced."""
    text = (EXAMPLES / example).read_text()
    replacements = [(r"^seed = .*$", f"seed = {seed}"), (r"^photo = .*$", f"photo = {json.dumps(str(photo))}")]
    if interactions is not None:
        replacements.append((r"^interactions = .*$", f"interactions = {interactions}"))
    if layout is not None:
        replacements.append((r"^preset = .*$", "layout = '''\n" + layout.strip("\n") + "\n'''"))
    for pattern, line in replacements:
        text, n = re.subn(pattern, lambda _: line, text, flags=re.M)
        if n != 1:
            sys.exit(f"examples/{example}: expected one line matching {pattern!r}, found {n}")
    return text


GNU_TIME = Path("/usr/bin/time")


def measured(command, log, timeout):
    """Runs `command` with its output in `log`; returns (exit status or 'timeout', wall s,
    peak resident MiB of that process alone).

    Linux keeps a process's peak RSS across exec, so a child forked from this Python process
    would start at this process's size: GNU time, small itself, starts the command and reports
    its peak. Without it, the figure is an upper bound."""
    started = time.perf_counter()
    peak_file = Path(log).with_suffix(".peak")
    if GNU_TIME.exists():
        command = [str(GNU_TIME), "-f", "%M", "-o", str(peak_file), *command]
    with open(log, "w") as out:
        process = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    timed_out = threading.Event()

    def stop():
        timed_out.set()
        os.killpg(process.pid, signal.SIGKILL)

    timer = threading.Timer(timeout, stop) if timeout else None
    if timer:
        timer.start()
    _, status, usage = os.wait4(process.pid, 0)
    process.returncode = os.waitstatus_to_exitcode(status)
    if timer:
        timer.cancel()
    wall = time.perf_counter() - started
    outcome = "timeout" if timed_out.is_set() else process.returncode
    peak_kib = usage.ru_maxrss
    if peak_file.exists():
        # GNU time writes "Command exited with non-zero status N" before the figure on failure.
        lines = peak_file.read_text().split()
        peak_kib = int(lines[-1]) if lines and lines[-1].isdigit() else peak_kib
    return outcome, wall, peak_kib / 1024.0


def failed(status, log):
    lines = Path(log).read_text(errors="replace").strip().splitlines()
    return f"exit {status}: {lines[-1] if lines else 'no output'}"


class Suite:
    def __init__(self, args):
        self.args = args
        self.vcp = str(Path(args.vcp).resolve())
        self.cache = Path(args.cache).resolve()
        stamp = time.strftime("%Y-%m-%dT%H%M", time.gmtime())
        self.results = Path(args.results or HERE / "runs" / f"{stamp}-{socket.gethostname()}-{args.mode}")
        self.results.mkdir(parents=True, exist_ok=True)
        self.work = self.cache / "work" / self.results.name
        self.work.mkdir(parents=True, exist_ok=True)
        self.tsv = open(self.results / "results.tsv", "w", newline="")
        self.rows = csv.DictWriter(self.tsv, FIELDS, delimiter="\t", lineterminator="\n")
        self.rows.writeheader()
        self.records = []

    @classmethod
    def reread(cls, args):
        """An earlier run, perhaps interrupted, from its results.tsv: to print its table again."""
        suite = cls.__new__(cls)
        suite.args = args
        suite.results = Path(args.results)
        try:
            with open(suite.results / "results.tsv", newline="") as f:
                suite.records = list(csv.DictReader(f, delimiter="\t"))
        except OSError as e:
            sys.exit(f"--results: {e}")
        modes = {r["mode"] for r in suite.records}
        if len(modes) != 1:
            sys.exit(f"{suite.results / 'results.tsv'}: expected the runs of one mode, found {sorted(modes) or 'none'}")
        args.mode = modes.pop()
        args.learners = list(dict.fromkeys(r["learner"] for r in suite.records))
        suite.tsv = open(os.devnull, "w")
        return suite

    def record(self, **row):
        row = {k: row.get(k, "") for k in FIELDS}
        self.rows.writerow(row)
        self.tsv.flush()
        self.records.append(row)
        shown = {k: row[k] for k in ("photo", "size", "layout", "seed", "learner", "status", "cells_optimal",
                                     "cells_judged", "success_rate", "env_steps", "wall_s", "peak_mib")}
        print("  " + " ".join(f"{k}={v}" for k, v in shown.items() if v != ""), file=sys.stderr, flush=True)

    def vcp_run(self, learner, text, directory, **key):
        """Runs one vcp job; records its figures."""
        directory.mkdir(parents=True, exist_ok=True)
        job = directory / "job.toml"
        job.write_text(text)
        out = directory / "run"
        command = [self.vcp, "run", str(job), "-o", str(out), "-q", "--threads", str(self.args.threads)]
        status, wall, peak = measured(command, directory / "log.txt", self.args.timeout)
        row = dict(key, learner=learner, wall_s=f"{wall:.1f}", peak_mib=f"{peak:.0f}")
        if status != 0:
            self.record(**row, status="timeout" if status == "timeout" else failed(status, directory / "log.txt"))
            return
        report = json.loads((out / "report.json").read_text())
        cells = report.get("cells_with_optimal_action") or ["", ""]
        evaluation = report["evaluation"]
        selection = report.get("selection_steps", 0)
        ratio = evaluation.get("steps_ratio")
        self.record(**row, status="ok", cells_optimal=cells[0], cells_judged=cells[1],
                    success_rate=f"{evaluation['success_rate']:.2f}",
                    steps_ratio="" if ratio is None else f"{ratio:.3f}",
                    interactions=report["interactions"], selection_steps=selection,
                    env_steps=report["interactions"] + selection)

    def pixel_run(self, views, job_text_, directory, seed, **key):
        job = tomllib.loads(job_text_)
        directory.mkdir(parents=True, exist_ok=True)
        command = [sys.executable, str(HERE / "pixel_fqi.py"), str(views), "--seed", str(seed),
                   "--interactions", str(self.args.pixel_interactions),
                   "--exploration", self.args.pixel_exploration,
                   "--episode-steps", str(job["rlvc"]["max_episode_steps"]),
                   "--discount", str(job["rlvc"]["discount"]),
                   "--episodes", str(job["evaluation"]["episodes"]),
                   "--max-steps", str(job["evaluation"]["max_steps"])]
        status, wall, peak = measured(command, directory / "log.txt", self.args.timeout)
        row = dict(key, seed=seed, learner="pixel", wall_s=f"{wall:.1f}", peak_mib=f"{peak:.0f}")
        if status != 0:
            self.record(**row, status="timeout" if status == "timeout" else failed(status, directory / "log.txt"))
            return
        result = json.loads((directory / "log.txt").read_text().strip().splitlines()[-1])
        cells = result["cells_with_optimal_action"]
        self.record(**row, status="ok", cells_optimal=cells[0], cells_judged=cells[1],
                    success_rate=f"{result['success_rate']:.2f}", interactions=result["interactions"],
                    selection_steps=0, env_steps=result["interactions"])

    def grid(self):
        known = layouts()
        names = self.args.layouts or list(known)
        unknown = [n for n in names if n not in known]
        if unknown:
            sys.exit(f"no layout named {', '.join(unknown)} (known: {', '.join(known)})")
        chosen = photo_sources.prepare(self.cache, self.args.photos)
        for photo in chosen:
            for size in self.args.sizes:
                path = self.cache / "photos" / SIZES[size].format(name=photo)
                for layout in names:
                    text, cells = known[layout]
                    examples = GRID_EXAMPLES[layout if text is None else
                                             "small" if cells <= SMALL_EXAMPLE_MAX_CELLS else "large"]
                    key = dict(mode="grid", photo=photo, size=size, layout=layout, cells=cells)
                    print(f"{photo} {size} {layout}", file=sys.stderr, flush=True)
                    place = self.work / f"{photo}-{size}-{layout}"
                    views = place / "views"
                    if "pixel" in self.args.learners and not views.exists():
                        render_job = place / "render.toml"
                        place.mkdir(parents=True, exist_ok=True)
                        render_job.write_text(job_text(examples["rlvc"], 1, path, text))
                        status, _, _ = measured([self.vcp, "render", str(render_job), "--views", "--episodes", "1",
                                                 "--steps", "1", "-o", str(views)], place / "render.txt", None)
                        if status != 0:
                            sys.exit(f"vcp render --views failed: {failed(status, place / 'render.txt')}")
                    for seed in self.args.seeds:
                        for learner in self.args.learners:
                            directory = place / f"seed-{seed}" / learner
                            if learner == "pixel":
                                self.pixel_run(views, job_text(examples["rlvc"], seed, path, text), directory,
                                               seed, **key)
                            else:
                                self.vcp_run(learner, job_text(examples[learner], seed, path, text,
                                                               self.args.interactions), directory,
                                             seed=seed, **key)
        self.grid_table()

    def navigation(self):
        chosen = photo_sources.prepare(self.cache, self.args.photos or NAVIGATION_PHOTOS)
        for photo in chosen:
            path = self.cache / "photos" / SIZES["own"].format(name=photo)
            for seed in self.args.seeds:
                print(f"{photo} navigation seed {seed}", file=sys.stderr, flush=True)
                for learner in self.args.learners:
                    if learner == "pixel":
                        continue
                    directory = self.work / f"{photo}-navigation" / f"seed-{seed}" / learner
                    self.vcp_run(learner, job_text(NAVIGATION_EXAMPLES[learner], seed, path), directory,
                                 mode="navigation", photo=photo, size="own", layout="navigation", seed=seed)
        self.navigation_table()

    def learners(self):
        return [l for l in self.args.learners if self.args.mode == "grid" or l != "pixel"]

    def grid_table(self):
        groups = {}
        for r in self.records:
            groups.setdefault((r["photo"], r["size"], r["layout"], r["cells"]), {}).setdefault(r["learner"], []).append(r)
        learners = self.learners()
        head = f"{'photo':<13}{'size':>5} {'layout':<9}{'cells':>5}"
        for learner in learners:
            head += f" | {learner + ' optimal':>13}{'cells':>9}{'success':>8}{'env steps':>10}{'wall s':>8}{'MiB':>6}"
        lines = [head, "-" * len(head)]
        totals = {l: [0, 0] for l in learners}
        for (photo, size, layout, cells), by in groups.items():
            line = f"{photo:<13}{size:>5} {layout:<9}{cells:>5}"
            for learner in learners:
                runs = by.get(learner, [])
                done = [r for r in runs if r["status"] == "ok"]
                optimal = sum(1 for r in done if r["cells_optimal"] == r["cells_judged"])
                totals[learner][0] += optimal
                totals[learner][1] += len(runs)
                cells_text = (f"{sum(int(r['cells_optimal']) for r in done)}/{sum(int(r['cells_judged']) for r in done)}"
                              if done else "-")
                success = f"{100 * sum(float(r['success_rate']) for r in done) / len(done):.0f}%" if done else "-"
                steps = f"{sum(int(r['env_steps']) for r in done) / len(done):.0f}" if done else "-"
                wall = f"{sum(float(r['wall_s']) for r in runs) / len(runs):.0f}" if runs else "-"
                mib = f"{max(float(r['peak_mib']) for r in runs):.0f}" if runs else "-"
                failures = len(runs) - len(done)
                verdict = f"{optimal}/{len(runs)}" + (f" ({failures} failed)" if failures else "")
                line += f" | {verdict:>13}{cells_text:>9}{success:>8}{steps:>10}{wall:>8}{mib:>6}"
            lines.append(line)
        lines.append("-" * len(head))
        lines.append("total: runs optimal in every cell, " + ", ".join(
            f"{l} {o}/{n} ({100 * o / n:.0f}%)" if n else f"{l} -" for l, (o, n) in totals.items()))
        self.finish(lines, "optimal = seeds whose greedy policy is optimal in every non-goal cell; cells = optimal cells "
                           "summed over seeds; success and env steps (interactions plus V-API's selection roll-outs) "
                           "are means over seeds, wall the mean, MiB the largest peak resident memory")

    def navigation_table(self):
        learners = self.learners()
        head = f"{'photo':<13}{'seed':>5}"
        for learner in learners:
            head += f" | {learner + ' success':>13}{'ratio':>7}{'env steps':>10}{'wall s':>8}{'MiB':>6}"
        lines = [head, "-" * len(head)]
        groups = {}
        for r in self.records:
            groups.setdefault((r["photo"], r["seed"]), {})[r["learner"]] = r
        totals = {l: [0, 0] for l in learners}
        for (photo, seed), by in groups.items():
            line = f"{photo:<13}{seed:>5}"
            for learner in learners:
                r = by.get(learner)
                if r is None:
                    line += f" | {'-':>13}{'':>7}{'':>10}{'':>8}{'':>6}"
                    continue
                totals[learner][1] += 1
                if r["status"] != "ok":
                    line += f" | {r['status'][:13]:>13}{'-':>7}{'-':>10}{float(r['wall_s']):>8.0f}{float(r['peak_mib']):>6.0f}"
                    continue
                success, ratio = float(r["success_rate"]), float(r["steps_ratio"] or "inf")
                totals[learner][0] += success >= 0.95 and ratio <= NAVIGATION_RATIO_GOALS[learner]
                line += (f" | {100 * success:>12.0f}%{r['steps_ratio'] or '-':>7}{r['env_steps']:>10}"
                         f"{float(r['wall_s']):>8.0f}{float(r['peak_mib']):>6.0f}")
            lines.append(line)
        lines.append("-" * len(head))
        lines.append("total: runs with success >= 95% and within the ratio goal, " + ", ".join(
            f"{l} {o}/{n} (<= {NAVIGATION_RATIO_GOALS[l]}x)" for l, (o, n) in totals.items()))
        self.finish(lines, "ratio = mean steps of the successful episodes over the optimum (RLJC: the straight "
                           "line's); env steps include V-API's selection roll-outs")

    def finish(self, lines, legend):
        header = (f"# {time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())} {socket.gethostname()}, {os.cpu_count()} cpus, "
                  f"load average {' '.join(open('/proc/loadavg').read().split()[:3])}, vcp --threads {self.args.threads}\n"
                  f"# {' '.join(sys.argv[1:])}\n# {legend}")
        table = "\n".join([header, *lines])
        (self.results / "table.txt").write_text(table + "\n")
        self.tsv.close()
        print(table)
        print(f"(runs in {self.results})", file=sys.stderr)


def listed(text):
    return [item for item in text.split(",") if item]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mode", choices=["grid", "navigation", "table"],
                        help="table: print the table of the run in --results again (from its results.tsv)")
    parser.add_argument("--vcp", help="the vcp binary")
    parser.add_argument("--cache", help="photos, packages and the runs' files")
    parser.add_argument("--results", help="where results.tsv and table.txt go [runs/<UTC>-<host>-<mode>]")
    parser.add_argument("--photos", type=listed, help="comma-separated names from photos.tsv [all; "
                        f"navigation: {','.join(NAVIGATION_PHOTOS)}]")
    parser.add_argument("--sizes", type=listed, default=list(SIZES), help="own,512 [both]")
    parser.add_argument("--layouts", type=listed, help=f"comma-separated [all: {','.join(layouts())}]")
    parser.add_argument("--seeds", type=lambda t: [int(s) for s in listed(t)], default=[1, 2, 3])
    parser.add_argument("--learners", type=listed, default=["rlvc", "vapi", "pixel"],
                        help="rlvc,vapi,pixel [all three]; navigation also takes rljc")
    parser.add_argument("--interactions", type=int,
                        help="every learner's interaction budget, the baseline's too [the examples' own; baseline 1000]")
    parser.add_argument("--pixel-interactions", type=int, help="the baseline's alone [--interactions, or 1000]")
    parser.add_argument("--pixel-exploration", choices=["uniform", "balanced"], default="uniform",
                        help="the baseline's draws: uniform, or balanced as vcp's exploration = \"balanced\" [uniform]")
    parser.add_argument("--threads", type=int, default=1, help="vcp run --threads (0: one per core)")
    parser.add_argument("--timeout", type=float, help="seconds after which a run is stopped and counted failed")
    args = parser.parse_args()
    if args.pixel_interactions is None:
        args.pixel_interactions = args.interactions or 1000
    for size in args.sizes:
        if size not in SIZES:
            parser.error(f"--sizes: {size!r} is not one of {', '.join(SIZES)}")
    known = ("rlvc", "vapi", "pixel", "rljc") if args.mode != "grid" else ("rlvc", "vapi", "pixel")
    for learner in args.learners:
        if learner not in known:
            parser.error(f"--learners: {learner!r} is not one of {', '.join(known)} ({args.mode})")
    if args.mode == "table":
        if not args.results:
            parser.error("table needs --results DIR")
        suite = Suite.reread(args)
        suite.grid_table() if args.mode == "grid" else suite.navigation_table()
        return
    if not (args.vcp and args.cache):
        parser.error(f"{args.mode} needs --vcp and --cache (run.sh passes them)")
    suite = Suite(args)
    suite.grid() if args.mode == "grid" else suite.navigation()


if __name__ == "__main__":
    main()
