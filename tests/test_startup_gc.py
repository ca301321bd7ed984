"""The collector around a command's start-up and exit (meshmark.pipeline.cli.startup): held over
the imports only, always back on for the work, and the exit's freeze only for a process's own
command line."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

PROBE_IMPORTS = """
import gc, json, sys
from meshmark.pipeline.cli import startup
seen = {}
with startup.imports():
    seen["held"] = not gc.isenabled()
    from meshmark.pipeline import scan  # noqa: F401
seen["enabled"] = gc.isenabled()
seen["frozen"] = gc.get_freeze_count()
seen["numba_target"] = "numba.np.arraymath" in sys.modules  # loaded by the target's set-up
frozen = gc.get_freeze_count()
with startup.imports():
    seen["held_again"] = not gc.isenabled()
seen["frozen_again"] = gc.get_freeze_count() - frozen
print(json.dumps(seen))
"""

PROBE_ERROR = """
import gc, json
from meshmark.pipeline.cli import startup
try:
    with startup.imports():
        raise ImportError("a missing optional module")
except ImportError:
    pass
seen = {"enabled": gc.isenabled(), "frozen": gc.get_freeze_count()}
with startup.imports(compiled=False):
    seen["held_after_error"] = not gc.isenabled()
print(json.dumps(seen))
"""

PROBE_MAIN = """
import gc, sys
from meshmark.pipeline.cli import main
sys.argv = ["meshmark", "--help"]
try:
    main(None if sys.argv[1:] and {own} else ["--help"])
except SystemExit:
    pass
print(gc.get_freeze_count(), gc.isenabled())
"""


def _probe(code: str, env: dict[str, str]) -> str:
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120, check=True)  # fmt: skip
    return out.stdout.strip().splitlines()[-1]


def test_imports_hold_the_collector_then_freeze_once_and_turn_it_back_on(cli_env):
    seen = json.loads(_probe(PROBE_IMPORTS, cli_env))
    assert seen["held"] and seen["enabled"]
    assert seen["frozen"] > 10_000  # modules, classes, numba's registries
    assert seen["numba_target"]
    assert not seen["held_again"] and seen["frozen_again"] == 0


def test_an_import_error_leaves_the_collector_on_and_nothing_frozen(cli_env):
    seen = json.loads(_probe(PROBE_ERROR, cli_env))
    assert seen == {"enabled": True, "frozen": 0, "held_after_error": True}


@pytest.mark.parametrize("own_command_line", [True, False])
def test_only_the_process_own_command_line_is_frozen_before_exit(cli_env, own_command_line):
    frozen, enabled = _probe(PROBE_MAIN.format(own=own_command_line), cli_env).split()
    assert enabled == "True"
    assert (int(frozen) > 0) is own_command_line


PROBE_MALLOC = """
import sys
from meshmark.pipeline.cli import startup
calls = []
startup.keep_freed_memory = lambda: calls.append(1) or True
from meshmark.pipeline.cli import main
sys.argv = ["meshmark", "--help"]
try:
    main(None if {own} else ["--help"])
except SystemExit:
    pass
print(len(calls))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_glibc_takes_the_allocator_settings():
    import ctypes

    try:
        ctypes.CDLL(None).mallopt  # noqa: B018
    except AttributeError:
        pytest.skip("no mallopt (not glibc)")
    out = subprocess.run([sys.executable, "-c", "from meshmark.pipeline.cli import startup; "
                          "print(startup.keep_freed_memory())"], capture_output=True, text=True,
                         timeout=120, check=True)  # fmt: skip
    assert out.stdout.strip() == "True"


@pytest.mark.parametrize("own_command_line", [True, False])
def test_only_the_process_own_command_line_keeps_freed_memory(cli_env, own_command_line):
    calls = _probe(PROBE_MALLOC.format(own=own_command_line), cli_env)
    assert int(calls) == int(own_command_line)


PROBE_MALLOC_COMMAND = """
import sys
from meshmark.pipeline.cli import startup
calls = []
startup.keep_freed_memory = lambda: calls.append(1) or True
from meshmark.pipeline.cli import main
sys.argv = ["meshmark"] + {args!r}
try:
    main(None)
except SystemExit:
    pass
print(len(calls))
"""


@pytest.mark.parametrize(("args", "kept"), [
    (["scan", "--help"], 1),
    (["--db", "watch", "scan", "--help"], 1),  # "watch" here is the --db option's value
    (["watch", "--help"], 0),
    (["--home", "/tmp/h", "watch", "--help"], 0),
])  # fmt: skip
def test_the_daemon_gives_freed_memory_back(cli_env, args, kept):
    """``watch`` runs until stopped: glibc must trim what it frees, or its peak stays for good."""
    calls = _probe(PROBE_MALLOC_COMMAND.format(args=args), cli_env)
    assert int(calls) == kept
