"""Run ``meshmark`` on many files in one child process (the suite starts it under RLIMIT_AS).

    python harness.py cases.json results.json

``cases.json``: ``[{"kind", "path_b64", "out_b64"}]`` (paths as base64 of their bytes, so
non-UTF-8 names survive). For each case, ``scan PATH`` and ``embed PATH --owner alice --out OUT``
run through :func:`meshmark.pipeline.cli.main` in-process with stderr captured, each under a
60 s alarm; ``results.json`` gets ``{kind: {"scan": [exit, stderr], "embed": [...]}}`` and the
process's peak RSS.
"""

from __future__ import annotations

import base64
import io
import json
import os
import resource
import signal
import sys


class Deadline(BaseException):
    """Raised by the alarm: not an Exception, so the CLI's own handler cannot swallow it."""


def _alarm(signum, frame):
    raise Deadline()


def run(argv: list[str]) -> tuple[int, str]:
    from meshmark.pipeline.cli import main

    captured = io.StringIO()
    saved = sys.stderr
    sys.stderr = captured
    signal.alarm(60)
    try:
        main(argv)
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 2
    except Deadline:
        code = -1
        captured.write("HARNESS: still running after 60 s\n")
    except BaseException as exc:  # noqa: BLE001 - reported, not hidden
        code = -2
        captured.write(f"HARNESS: {type(exc).__name__}: {exc}\n")
    finally:
        signal.alarm(0)
        sys.stderr = saved
    return code, captured.getvalue()


def main() -> None:
    signal.signal(signal.SIGALRM, _alarm)
    with open(sys.argv[1], encoding="utf-8") as handle:
        cases = json.load(handle)
    results: dict = {}
    for case in cases:
        path = os.fsdecode(base64.b64decode(case["path_b64"]))
        out = os.fsdecode(base64.b64decode(case["out_b64"]))
        results[case["kind"]] = {
            "scan": run(["scan", path]),
            "embed": run(["embed", path, "--owner", "alice", "--out", out]),
        }
    usage = resource.getrusage(resource.RUSAGE_SELF)
    results["__peak_rss_kb__"] = usage.ru_maxrss
    with open(sys.argv[2], "w", encoding="utf-8") as handle:
        json.dump(results, handle)


if __name__ == "__main__":
    main()
