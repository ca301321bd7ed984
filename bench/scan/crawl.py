"""Crawl benchmark: whole-process ``meshmark scan --json f1 ... f200``, 1 and 2 worker processes.

    python bench/scan/crawl.py [--assets 60] [--owners-per-asset 4] [--repeats 2]
                               [--work DIR] [--out bench/scan/RESULTS.md] [--fraction 1]

``--out`` replaces this benchmark's section of the file (between its markers; appended if
absent), leaving ``run.py``'s results above it. ``--fraction 0.1`` scans a tenth of the suspects
of each kind (for trying the script; the figures are for the whole 200).

A forensic crawl: 200 suspects of about 10k vertices against a registry of ``--assets`` real
assets (default 60), each made by the real ``embed_file`` (robust profile, default settings: 64
bits, 60 dB, ``shortlist_k`` 16) for ``--owners-per-asset`` owners drawn from a pool of 20, in a
fresh SQLite registry under a temporary home (real master key, Alembic schema). Assets are
generated shapes (:mod:`meshmark.testing.shapes`): 3 in 4 ``blob(5, seed)`` (10,242 vertices),
1 in 4 ``rounded_box(5, exponent)`` with a random stretch (10,242 vertices).

The suspects (PLY), each with the answer a scan must give:

* 50 **marked**: an issued copy byte for byte (the issued-copy hash finds its asset at once);
* 30 **noise**: an issued copy with uniform noise, 0.05-0.1 % of the mean vertex-centroid
  distance (``attacks.add_noise``, a seed per file);
* 30 **crop**: an issued copy with 5-10 % of its vertices cut off by a plane (``attacks.crop``,
  a random direction per file);
* 30 **simplified**: an issued copy decimated by 10-20 % (``attacks.simplify``, MeshLab);
* 60 **unrelated**: models never registered: 30 ``blob(5)`` of other seeds (the same family as
  the assets: the hardest kind for the shortlist and the fill gate), 15 rounded boxes of other
  exponents, 15 boxes (``box(40)``, 9,602 vertices) of random proportions.

A marked suspect is right when the verdict is ``match`` naming its asset and owner, an unrelated
one when it is ``no_match``. Each run is the real CLI in a subprocess,
``meshmark --home H scan --json --workers W f1 ... f200`` (stdout a pipe, so no progress bar),
timed from the parent: wall clock and the CPU time of the process and its workers
(sampled from ``/proc``). ``--workers 1`` and ``--workers 2`` alternate, ``--repeats`` times each;
the JSON of every run must be byte-identical to the first one's (else exit 1). Then one file's
scan is broken down in a fresh process (start-up and imports; the first scan, which loads
numba's compiled kernels from their cache; a warm scan), and every suspect is scanned once
in-process with timers around the phases ``scan_file`` calls (the same timers as
``bench/scan/run.py``, patched at run time), averaged per kind of suspect.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # bench/common.py
sys.path.insert(0, str(HERE))  # bench/scan/run.py (PhaseTimers)

from common import command_line, git_revision, machine, now  # noqa: E402

OWNER_POOL = [f"customer-{i:02d}" for i in range(20)]
KINDS = ("marked", "noise", "crop", "simplified", "unrelated")
COUNTS = {"marked": 50, "noise": 30, "crop": 30, "simplified": 30, "unrelated": 60}
TARGET_FILES_PER_S = 5.0


def autogroup() -> str:
    try:
        return Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip()
    except OSError:
        return "unknown"


def loadavg() -> str:
    return " / ".join(f"{x:.2f}" for x in os.getloadavg())


# --------------------------------------------------------------------------- the world


def asset_mesh(i: int, rng: np.random.Generator):
    from meshmark.testing.shapes import blob, rounded_box

    if i % 4 == 3:
        mesh = rounded_box(5, exponent=float(rng.uniform(3.0, 10.0)))
        return mesh.with_vertices(mesh.vertices * rng.uniform(0.6, 1.6, 3)), "rounded_box"
    return blob(5, seed=100 + i), "blob"


def unrelated_mesh(j: int, rng: np.random.Generator):
    from meshmark.testing.shapes import blob, box, rounded_box

    if j < 30:
        return blob(5, seed=5000 + j)
    if j < 45:
        mesh = rounded_box(5, exponent=float(rng.uniform(3.0, 10.0)))
        return mesh.with_vertices(mesh.vertices * rng.uniform(0.6, 1.6, 3))
    return box(40, size=tuple(float(x) for x in rng.uniform(0.5, 2.0, 3)))


def build(work: Path, n_assets: int, owners_per_asset: int, fraction: float) -> dict:
    """The registry and the 200 suspects under ``work`` (kept: a second run reuses them)."""
    manifest_path = work / "manifest.json"
    if manifest_path.is_file():
        manifest = json.loads(manifest_path.read_text())
        if (manifest["assets"], manifest["owners_per_asset"], manifest["fraction"]) == (
            n_assets, owners_per_asset, fraction
        ):
            print(f"reusing the registry and suspects in {work}", flush=True)
            return manifest
        shutil.rmtree(work)
    from meshmark.core.mesh import Mesh
    from meshmark.pipeline.config import load_settings
    from meshmark.pipeline.connect import open_repository
    from meshmark.pipeline.embed import embed_file
    from meshmark.plugins.formats import read_mesh, write_ply_mesh
    from meshmark.testing import attacks

    t0 = time.perf_counter()
    rng = np.random.default_rng(20261217)
    home = work / "home"
    settings = load_settings(home=home, environ={})
    repo = open_repository(settings, create=True)
    for owner in OWNER_POOL:
        repo.add_owner(owner)
    issued = []  # (asset_id, owner, path)
    shapes: Counter[str] = Counter()
    for i in range(n_assets):
        mesh, family = asset_mesh(i, rng)
        shapes[family] += 1
        source = work / "sources" / f"asset-{i:03d}.ply"
        write_ply_mesh(source, mesh.vertices, mesh.faces)
        owners = [str(o) for o in rng.choice(OWNER_POOL, owners_per_asset, replace=False)]
        for r in embed_file(source, owners, work / "delivered" / f"asset-{i:03d}",
                            settings=settings, repo=repo):  # fmt: skip
            issued.append((r.asset_id, r.owner_id, str(r.output)))
        if (i + 1) % 10 == 0:
            print(f"  {i + 1} assets registered ({time.perf_counter() - t0:.0f} s)", flush=True)
    repo.close()
    build_s = time.perf_counter() - t0

    suspects = work / "suspects"
    suspects.mkdir(parents=True, exist_ok=True)
    entries = []
    picks = rng.permutation(len(issued))
    cursor = 0

    def next_issue() -> tuple[str, str, str]:
        nonlocal cursor
        chosen = issued[picks[cursor % len(picks)]]
        cursor += 1
        return chosen

    counts = {kind: max(1, round(c * fraction)) for kind, c in COUNTS.items()}
    for kind in KINDS[:-1]:
        for n in range(counts[kind]):
            asset_id, owner, path = next_issue()
            target = suspects / f"{kind}-{n:03d}.ply"
            if kind == "marked":
                shutil.copyfile(path, target)
            else:
                document = read_mesh(path)
                mesh = Mesh.from_arrays(document.positions, document.faces)
                if kind == "noise":
                    mesh = attacks.add_noise(mesh, float(rng.uniform(5e-4, 1e-3)), seed=n)
                elif kind == "crop":
                    direction = rng.normal(size=3)
                    mesh = attacks.crop(mesh, float(rng.uniform(0.05, 0.10)),
                                        axis=direction / np.linalg.norm(direction))  # fmt: skip
                else:
                    mesh = attacks.simplify(mesh, float(rng.uniform(0.10, 0.20)))
                write_ply_mesh(target, mesh.vertices, mesh.faces)
            entries.append({"file": str(target), "kind": kind, "asset_id": asset_id,
                            "owner_id": owner})  # fmt: skip
    for j in range(counts["unrelated"]):
        mesh = unrelated_mesh(round(j / fraction) if fraction < 1 else j, rng)
        target = suspects / f"unrelated-{j:03d}.ply"
        write_ply_mesh(target, mesh.vertices, mesh.faces)
        entries.append({"file": str(target), "kind": "unrelated", "asset_id": None,
                        "owner_id": None})  # fmt: skip
    order = rng.permutation(len(entries))  # a crawl meets them mixed
    manifest = {
        "assets": n_assets, "owners_per_asset": owners_per_asset, "fraction": fraction,
        "counts": counts, "home": str(home),
        "issued": len(issued), "shapes": dict(shapes), "build_s": build_s,
        "suspects": [entries[k] for k in order],
    }
    manifest_path.write_text(json.dumps(manifest, indent=1))
    return manifest


def suspect_sizes(manifest: dict) -> tuple[int, int, int]:
    from meshmark.plugins.formats import read_mesh

    counts = [len(read_mesh(s["file"]).positions) for s in manifest["suspects"]]
    return min(counts), int(statistics.median(counts)), max(counts)


# --------------------------------------------------------------------------- checking


def judge(manifest: dict, documents: list[dict]) -> dict[str, Counter]:
    """Per kind: right / wrong (and which wrong answer) for every suspect."""
    tally: dict[str, Counter] = defaultdict(Counter)
    assert len(documents) == len(manifest["suspects"])
    for expect, got in zip(manifest["suspects"], documents, strict=True):
        assert got["file"] == expect["file"]
        best = got["best"] or {}
        if expect["asset_id"] is None:
            ok = got["verdict"] == "no_match"
        else:
            ok = (got["verdict"] == "match" and best.get("asset_id") == expect["asset_id"]
                  and best.get("owner_id") == expect["owner_id"])  # fmt: skip
        tally[expect["kind"]]["right" if ok else "wrong"] += 1
        tally[expect["kind"]][got["verdict"]] += 1
        if got["verdict"] == "match" and not ok:
            tally[expect["kind"]]["wrong owner or asset"] += 1
    return tally


# --------------------------------------------------------------------------- timing


def meshmark_command() -> list[str]:
    exe = Path(sys.executable).with_name("meshmark")
    return [str(exe)] if exe.is_file() else [sys.executable, "-m", "meshmark.pipeline.cli"]


def _proc_stats() -> dict[int, tuple[int, float]]:
    """pid -> (parent pid, CPU seconds so far) of every process (Linux ``/proc``)."""
    tick = os.sysconf("SC_CLK_TCK")
    stats = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as handle:
                fields = handle.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        stats[int(entry)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) / tick)
    return stats


class TreeCpu:
    """CPU seconds of a process and all its descendants (the fork server's workers are not
    waited for by the command, so ``RUSAGE_CHILDREN`` misses them), sampled every 0.2 s."""

    def __init__(self, root: int) -> None:
        self.root = root
        self.seen: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.2):
            stats = _proc_stats()
            tree = {self.root}
            grew = True
            while grew:
                grew = False
                for pid, (ppid, _) in stats.items():
                    if ppid in tree and pid not in tree:
                        tree.add(pid)
                        grew = True
            for pid in tree & stats.keys():
                self.seen[pid] = max(self.seen.get(pid, 0.0), stats[pid][1])

    def stop(self) -> float:
        self._stop.set()
        self._thread.join()
        return sum(self.seen.values())


def whole_process(manifest: dict, workers: int) -> dict:
    files = [s["file"] for s in manifest["suspects"]]
    env = {k: v for k, v in os.environ.items() if not k.startswith("MESHMARK_")}
    load_before = loadavg()
    t0 = time.perf_counter()
    process = subprocess.Popen(
        [*meshmark_command(), "--home", manifest["home"], "scan", "--json",
         "--workers", str(workers), *files],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    sampler = TreeCpu(process.pid)
    stdout, stderr = process.communicate(timeout=3600)
    wall = time.perf_counter() - t0
    cpu = sampler.stop()
    return {"workers": workers, "wall_s": wall, "cpu_s": cpu, "files_per_s": len(files) / wall,
            "returncode": process.returncode, "stdout": stdout, "stderr": stderr,
            "load_before": load_before, "load_after": loadavg()}  # fmt: skip


PROBE = r"""
import json, sys, time
t0 = time.perf_counter()
import meshmark.pipeline.cli  # what `meshmark` imports before any command
t_cli = time.perf_counter()
from meshmark.pipeline import crawl
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.scan import scan_file
t_scan = time.perf_counter()
settings = load_settings(home=sys.argv[1], environ={})
repo = crawl.open_crawl_repository(settings)
t_open = time.perf_counter()
times = []
for _ in range(3):
    t = time.perf_counter()
    scan_file(sys.argv[2], settings=settings, repo=repo)
    times.append(time.perf_counter() - t)
repo.close()
print(json.dumps({"import_cli": t_cli - t0, "import_scan": t_scan - t_cli,
                  "open_registry": t_open - t_scan, "first_scan": times[0],
                  "warm_scan": min(times[1:])}))
"""


def startup_probe(manifest: dict, path: str) -> dict:
    """One fresh process: imports, registry open, first and warm scan of ``path`` (seconds)."""
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", PROBE, manifest["home"], path],
                          capture_output=True, text=True, timeout=600, check=True)  # fmt: skip
    probe = json.loads(done.stdout.strip().splitlines()[-1])
    probe["process"] = time.perf_counter() - t0
    return probe


def phases_per_kind(manifest: dict) -> tuple[dict[str, dict[str, float]], dict[str, int]]:
    """Mean CPU seconds per phase of ``scan_file``, per kind of suspect (one warm process)."""
    import functools

    from run import PhaseTimers

    class CpuTimers(PhaseTimers):
        """``bench/scan/run.py``'s timers, counting this process's CPU time, not wall time
        (other jobs share the cores)."""

        def _wrap(self, fn, phase):
            @functools.wraps(fn)
            def timed(*args, **kwargs):
                t0 = time.process_time()
                try:
                    return fn(*args, **kwargs)
                finally:
                    self.totals[phase] += time.process_time() - t0

            return timed

    from meshmark.pipeline import crawl
    from meshmark.pipeline.config import load_settings
    from meshmark.pipeline.scan import scan_file

    settings = load_settings(home=manifest["home"], environ={})
    repo = crawl.open_crawl_repository(settings)
    scan_file(manifest["suspects"][0]["file"], settings=settings, repo=repo)  # warm-up
    sums: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    n: Counter[str] = Counter()
    tested: Counter[str] = Counter()
    timers = CpuTimers(repo)
    with timers.installed():
        for suspect in manifest["suspects"]:
            t0 = time.process_time()
            result = scan_file(suspect["file"], settings=settings, repo=repo)
            total = time.process_time() - t0
            phases = timers.take()
            tested[suspect["kind"]] += result.assets_tested
            tested["all"] += result.assets_tested
            phases["other"] = total - sum(v for k, v in phases.items() if not k.startswith(" "))
            phases["total"] = total
            for phase, seconds in phases.items():
                sums[suspect["kind"]][phase] += seconds
                sums["all"][phase] += seconds
            n[suspect["kind"]] += 1
            n["all"] += 1
    repo.close()
    means = {kind: {p: s / n[kind] for p, s in phases.items()} for kind, phases in sums.items()}
    for kind, mean in means.items():
        mean["assets tested (count)"] = tested[kind] / n[kind]
        mean["detect per asset tested"] = (
            sums[kind]["key tests (detect)"] / tested[kind] if tested[kind] else 0.0
        )
    return means, dict(n)


# --------------------------------------------------------------------------- report


def render(args, manifest, sizes, runs, tally, probe, phases, n_kind, started_load) -> str:
    shapes = ", ".join(f"{v} {k}" for k, v in manifest["shapes"].items())
    out = [
        "## A forensic crawl: 200 suspects, whole process, 1 and 2 workers (`crawl.py`)",
        "",
        f"Command: `{command_line()}` (from the repository root, with the project's venv)  ",
        f"Date: {now()}, revision {git_revision()}  ",
        f"Machine: {machine().replace('load average at start', 'load average')}; "
        f"load average before the first timed run {started_load}; each run's own "
        "before/after below (other jobs on the machine show there).",
        "",
        "### Setup",
        "",
        f"- Registry: {manifest['assets']} assets ({shapes}, 10,242 vertices each), "
        f"{manifest['issued']} issued copies ({manifest['owners_per_asset']} owners per asset "
        f"out of {len(OWNER_POOL)}), made by the real `embed_file` in a fresh "
        f"SQLite registry (robust profile, 64 bits, 60 dB, `shortlist_k` 16); built in "
        f"{manifest['build_s']:.0f} s.",
        f"- Suspects: {len(manifest['suspects'])} PLY files, {sizes[0]:,} / {sizes[1]:,} / "
        f"{sizes[2]:,} vertices (min / median / max), in a shuffled order: "
        + ", ".join(f"{manifest['counts'][k]} {k}" for k in KINDS)
        + " (see the script's docstring).",
        "- Timed: `meshmark --home H scan --json --workers W f1 ... f200` in a subprocess "
        "(stdout a pipe: no progress bar), W = 1 and 2 alternating; wall clock, and the CPU "
        "time of the process with its workers and fork server (sampled from /proc every "
        "0.2 s).",
        "",
        "### Whole-process speed",
        "",
        "| run | workers | wall s | files/s | CPU s | exit | JSON = run 1's | load before | load after |",  # noqa: E501
        "|---:|---:|---:|---:|---:|---:|---|---|---|",
    ]
    first = runs[0]["stdout"]
    for i, r in enumerate(runs, 1):
        out.append(
            f"| {i} | {r['workers']} | {r['wall_s']:.1f} | {r['files_per_s']:.2f} | "
            f"{r['cpu_s']:.1f} | {r['returncode']} | {'yes' if r['stdout'] == first else 'NO'} | "
            f"{r['load_before']} | {r['load_after']} |"
        )
    by_w = {w: [r for r in runs if r["workers"] == w] for w in (1, 2)}
    med = {w: statistics.median(r["files_per_s"] for r in rs) for w, rs in by_w.items()}
    pair_ratios = [b["files_per_s"] / a["files_per_s"] for a, b in zip(by_w[1], by_w[2],
                                                                        strict=False)]
    cpu_per_file = {w: statistics.median(r["cpu_s"] for r in rs) / len(manifest["suspects"])
                    for w, rs in by_w.items()}  # fmt: skip
    bound = {w: w / cpu_per_file[w] for w in by_w}  # files/s if each worker had a core
    out += [
        "",
        f"CPU per file, whole process included: {cpu_per_file[1] * 1000:.0f} ms with 1 worker, "
        f"{cpu_per_file[2] * 1000:.0f} ms with 2. The kernel shares the CPUs out per session "
        f"(`sched_autogroup_enabled` = {autogroup()}): while other sessions keep the cores "
        "busy, a session gets its share whatever its number of processes, so a second worker "
        "makes the crawl faster in wall time only when a core is free. With the cores free, the "
        f"CPU time bounds the rate at {bound[1]:.1f} files/s for 1 worker and {bound[2]:.1f} "
        "for 2 (cores used / CPU seconds per file, an upper bound: not measured).",
        "",
        f"Median files/s: **{med[1]:.2f}** with `--workers 1`, **{med[2]:.2f}** with "
        f"`--workers 2` (target >= {TARGET_FILES_PER_S:g} with both cores: "
        f"{'met' if med[2] >= TARGET_FILES_PER_S else 'missed'} in this run). "
        f"Speed-up of 2 workers over 1, per adjacent pair: "
        + ", ".join(f"{x:.2f}x" for x in pair_ratios) + ".",
        "",
        "### Verdicts (every run's JSON is the same; run 1's)",
        "",
        "| suspects | files | right | match | no_match | wrong owner or asset |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for kind in KINDS:
        t = tally[kind]
        out.append(f"| {kind} | {manifest['counts'][kind]} | {t['right']} | {t['match']} | "
                   f"{t['no_match']} | {t['wrong owner or asset']} |")  # fmt: skip
    right = sum(tally[k]["right"] for k in KINDS)
    out += [
        "",
        f"{right} of {len(manifest['suspects'])} right. A marked suspect is right when it is "
        "`match` naming its asset and owner; an unrelated one when it is `no_match`.",
        "",
        "### Where one file's time goes",
        "",
        "A fresh process (as each worker would be without the fork server): wall seconds, "
        "at the load average above.",
        "",
        "| import the CLI | import the scan stack | open the registry | first scan | warm scan "
        "| whole probe process |",
        "|---:|---:|---:|---:|---:|---:|",
        f"| {probe['import_cli']:.2f} | {probe['import_scan']:.2f} | "
        f"{probe['open_registry']:.2f} | {probe['first_scan']:.2f} | {probe['warm_scan']:.3f} "
        f"| {probe['process']:.2f} |",
        "",
        "The first scan in a process loads numba's compiled kernels from their on-disk cache "
        "(most of it the shape signature's); the crawl's fork server imports the scan stack "
        "and loads those kernels once, and forks warm workers.",
        "",
        "Warm, in one process, every suspect once: mean CPU ms per file and phase (phases as in "
        "`bench/scan/RESULTS.md`; `key load` is the sealed-key query, cached per process by "
        "the crawl's repository, plus each key's decryption).",
        "",
    ]
    kinds = [*KINDS, "all"]
    extra = ("assets tested (count)", "detect per asset tested")
    names = [p for p in phases["all"] if p not in ("other", "total", *extra)]
    out.append("| phase | " + " | ".join(f"{k} ({n_kind[k]})" for k in kinds) + " |")
    out.append("|---|" + "---:|" * len(kinds))
    for name in [*names, "other", "total", extra[1]]:
        out.append(f"| {name} | " + " | ".join(
            f"{phases[k].get(name, 0.0) * 1000:.1f}" for k in kinds) + " |")
    out.append(f"| {extra[0]} | " + " | ".join(
        f"{phases[k][extra[0]]:.1f}" for k in kinds) + " |")
    out += [
        "",
        "`key tests (detect)` is the cost that grows with the assets tested: a suspect that "
        "matches stops at its asset, one that matches nothing tests the whole shortlist.",
    ]
    return "\n".join(out) + "\n"


BEGIN, END = "<!-- bench/scan/crawl.py: begin -->", "<!-- bench/scan/crawl.py: end -->"


def write_section(path: Path, report: str) -> None:
    """Replace this benchmark's section of ``path`` (or append it)."""
    text = path.read_text() if path.is_file() else ""
    section = f"{BEGIN}\n{report}{END}\n"
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        text = head + section + rest.split(END, 1)[1].lstrip("\n")
    else:
        text = text.rstrip("\n") + ("\n\n" if text else "") + section
    path.write_text(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--assets", type=int, default=60)
    parser.add_argument("--owners-per-asset", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--work", type=Path, default=None,
                        help="keep the registry and suspects here (reused by the next run)")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--fraction", type=float, default=1.0)
    args = parser.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="meshmark-crawl-"))
    work.mkdir(parents=True, exist_ok=True)
    print(f"building in {work} (load {loadavg()})", flush=True)
    manifest = build(work, args.assets, args.owners_per_asset, args.fraction)
    sizes = suspect_sizes(manifest)
    started_load = loadavg()
    runs = []
    for repeat in range(args.repeats):
        for workers in (1, 2):
            run = whole_process(manifest, workers)
            runs.append(run)
            print(f"  run {len(runs)} (repeat {repeat + 1}): --workers {workers}: "
                  f"{run['wall_s']:.1f} s, {run['files_per_s']:.2f} files/s, exit "
                  f"{run['returncode']}, load {run['load_after']}", flush=True)  # fmt: skip
    documents = json.loads(runs[0]["stdout"])
    tally = judge(manifest, documents)
    probe = startup_probe(manifest, manifest["suspects"][0]["file"])
    phases, n_kind = phases_per_kind(manifest)
    report = render(args, manifest, sizes, runs, tally, probe, phases, n_kind, started_load)
    print(report)
    if args.out is not None:
        write_section(args.out, report)
    same = all(r["stdout"] == runs[0]["stdout"] for r in runs)
    clean = all(r["stderr"] == "" for r in runs)
    if not same:
        print("the runs' JSON differ", file=sys.stderr)
    if not clean:
        print("stderr was not empty:\n" + runs[0]["stderr"][:2000], file=sys.stderr)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
