"""CPU seconds by stage of one ``embed_file`` in a fresh process (prints one JSON line).

Each stage is timed by the CPU time of its own thread (``time.thread_time``): the registration
reference runs on a second thread beside the key (pipeline.embed._beside), and is reported
apart as ``reference(thread)``. ``rusage_total``: the whole process's user + system seconds
(interpreter start, imports, every thread), ``sys`` its system part; ``numba_load``: the
dispatchers' loading of their cached kernels (``numba_n`` of them). Indented stages are parts of
``key``; ``mark`` is timed in the calibration's trials and the copy both. Run as the command
runs (the collector held over the imports, as meshmark.pipeline.cli.startup does);
``--mallopt`` first calls startup.keep_freed_memory, as the console script does.

    python bench/speed/embed_stages.py FILE [--mallopt]
"""

from __future__ import annotations

import time

T0 = time.process_time()

import json  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402


def main() -> int:
    from meshmark.pipeline.cli import startup

    if "--mallopt" in sys.argv and hasattr(startup, "keep_freed_memory"):
        startup.keep_freed_memory()
    with startup.imports():
        from meshmark.core import api
        from meshmark.core.robust import embedding, informed
        from meshmark.pipeline import embed as E
        from meshmark.pipeline.admin import init_registry
        from meshmark.pipeline.config import load_settings
        from meshmark.pipeline.connect import open_repository
    times: dict[str, float] = {"imports": time.process_time() - T0}
    import numba.core.dispatcher as nd

    compile_ = nd.Dispatcher.compile

    def loading(self, sig):
        s = time.thread_time()
        try:
            return compile_(self, sig)
        finally:
            times["numba_load"] = times.get("numba_load", 0.0) + time.thread_time() - s
            times["numba_n"] = times.get("numba_n", 0) + 1

    nd.Dispatcher.compile = loading

    def timing(name, fn):
        def wrapped(*a, **k):
            s = time.thread_time()
            try:
                return fn(*a, **k)
            finally:
                times[name] = times.get(name, 0.0) + time.thread_time() - s

        return wrapped

    for mod, attr, name in (
        (E, "sha256_file", "hash"), (E, "read_mesh", "read"), (E, "weld_and_clean", "weld"),
        (api, "analyze", "analyse"), (api, "create_key", "key"),
        (embedding, "key_params", "  key_params"), (embedding, "table_and_survey", "  table"),
        (embedding, "mark", "mark (trials and copy)"), (informed, "noise_bias", "  noise_bias"),
        (api, "embed", "embed"), (E, "apply_displacement", "carry-back"),
        (E, "_deliver", "write+record"), (E, "reference_for", "reference(thread)"),
    ):  # fmt: skip
        setattr(mod, attr, timing(name, getattr(mod, attr)))
    home = Path(tempfile.mkdtemp(prefix="meshmark-stages-"))
    settings = load_settings(home=home)
    init_registry(settings)
    repo = open_repository(settings)
    repo.add_owner("x")
    (home / "out").mkdir()
    s = time.process_time()
    E.embed_file(sys.argv[1], ["x"], home / "out", settings=settings, repo=repo)
    times["embed_file (all threads)"] = time.process_time() - s
    repo.close()
    r = resource.getrusage(resource.RUSAGE_SELF)
    times["rusage_total"] = r.ru_utime + r.ru_stime
    times["sys"] = r.ru_stime
    times["minflt"] = r.ru_minflt
    print(json.dumps({k: round(v, 3) for k, v in times.items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
