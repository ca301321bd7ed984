"""Specification of the ``meshmark`` command line, end to end in subprocesses, and of its settings.

The story runs once per module (``story``): a registry, five owners, a 10k-vertex model marked for
each, every copy attacked differently; then unmarked, differently keyed and foreign models, broken
files and the admin commands. Each test checks one promise of the public contract on its record.
"""

from __future__ import annotations

import base64
import io
import json
import os
import subprocess
import sys
import time
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from meshmark.core import api
from meshmark.core.hashing import owner_codeword
from meshmark.core.mesh import Mesh
from meshmark.pipeline.cli import main
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.embed import load_asset_key
from meshmark.pipeline.errors import ConfigError
from meshmark.plugins.cleaning import apply_displacement, weld_and_clean
from meshmark.plugins.formats import read_mesh, write_ply_mesh
from meshmark.testing import attacks
from meshmark.testing.shapes import blob

OWNERS = ("o1", "o2", "o3", "o4", "o5")
ATTACKS = {
    "o1": ("noise 0.1 %", lambda m: attacks.add_noise(m, 0.001, seed=1)),
    "o2": ("20 % simplification", lambda m: attacks.simplify(m, 0.2)),
    "o3": ("10 % crop", lambda m: attacks.crop(m, 0.1)),
    "o4": ("rigid motion + reordering",
           lambda m: attacks.shuffle_order(attacks.random_rigid(m, seed=4, scale=3.0), seed=4)),
    "o5": ("noise 0.05 % + 10 % simplification",
           lambda m: attacks.simplify(attacks.add_noise(m, 0.0005, seed=5), 0.1)),
}
MESHMARK_ENV = ("MESHMARK_HOME", "MESHMARK_DB", "MESHMARK_MASTER_KEY", "MESHMARK_CONFIG")


@dataclass
class Run:
    args: tuple[str, ...]
    returncode: int
    stdout: str
    stderr: str
    seconds: float = 0.0

    def json(self) -> Any:
        return json.loads(self.stdout)


@dataclass
class Cli:
    """Runs the CLI with one home and keeps every output it saw.

    ``cli.sub(...)`` is a real subprocess (``python -m meshmark.pipeline.cli``): used wherever
    the contract is about the process (exit codes, stderr, no traceback). ``cli(...)`` calls
    the same ``main()`` in this process, with stdout and stderr captured, to keep the story fast.
    """

    home: Path
    transcript: list[Run] = field(default_factory=list)
    _started: float = 0.0

    def sub(self, *args: object) -> Run:
        self._started = time.perf_counter()
        env = {k: v for k, v in os.environ.items() if k not in MESHMARK_ENV}
        env["MESHMARK_HOME"] = str(self.home)
        done = subprocess.run(
            [sys.executable, "-m", "meshmark.pipeline.cli", *map(str, args)],
            env=env, capture_output=True, text=True, timeout=120,
        )
        return self._keep(Run(tuple(map(str, args)), done.returncode, done.stdout, done.stderr))

    def __call__(self, *args: object) -> Run:
        self._started = time.perf_counter()
        saved = {name: os.environ.pop(name, None) for name in MESHMARK_ENV}
        os.environ["MESHMARK_HOME"] = str(self.home)
        out, err, code = io.StringIO(), io.StringIO(), 0
        try:
            with redirect_stdout(out), redirect_stderr(err):
                try:
                    main([str(a) for a in args])
                except SystemExit as exc:
                    code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
        finally:
            for name, value in saved.items():
                os.environ.pop(name, None)
                if value is not None:
                    os.environ[name] = value
        return self._keep(Run(tuple(map(str, args)), code, out.getvalue(), err.getvalue()))

    def _keep(self, run: Run) -> Run:
        run.seconds = time.perf_counter() - self._started
        self.transcript.append(run)
        return run

    def ok(self, *args: object) -> Run:
        run = self(*args)
        assert run.returncode == 0, (run.args, run.stdout, run.stderr)
        return run


def attack_file(source: Path, attack, target: Path) -> Path:
    document = read_mesh(source)
    attacked = attack(Mesh.from_arrays(document.positions, document.faces))
    write_ply_mesh(target, attacked.vertices, attacked.faces)
    return target


@pytest.fixture(scope="module")
def story(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The whole CLI story, run once; tests below read its record."""
    root = tmp_path_factory.mktemp("cli")
    cli, other_cli = Cli(root / "home"), Cli(root / "other-home")
    model = root / "models" / "sculpture.ply"
    mesh = blob()
    write_ply_mesh(model, mesh.vertices, mesh.faces)
    record: dict[str, Any] = {"root": root, "cli": cli, "other_cli": other_cli, "model": model}

    init = cli.sub("init", "--json")
    assert init.returncode == 0, init.stderr
    record["init"] = init.json()
    for owner in OWNERS:
        cli.ok("owners", "add", owner, "--name", f"Customer {owner}", "--email",
               f"{owner}@example.com", "--json")
    cli.ok("owners", "add", "outsider")
    embed_run = cli.sub("embed", model, *[f"--owner={o}" for o in OWNERS], "--out", root / "out",
                        "--json")
    assert embed_run.returncode == 0, embed_run.stderr
    embed = record["embed"] = embed_run.json()
    asset_id = embed[0]["asset_id"]
    record["asset_id"] = asset_id

    # a second asset, whose only owner is "outsider"
    other_model = root / "models" / "vase.ply"
    other_mesh = blob(subdivisions=4, seed=23)  # any other asset will do: keep it small
    write_ply_mesh(other_model, other_mesh.vertices, other_mesh.faces)
    record["other_embed"] = cli.ok("embed", other_model, "--owner", "outsider", "--out",
                                   root / "vase-outsider.ply", "--json").json()

    # every copy leaked through its own attack, scanned in one call
    leaks = [attack_file(root / "out" / o / model.name, ATTACKS[o][1], root / "leaks" / f"{o}.ply")
             for o in OWNERS]
    record["scan_leaks"] = cli.sub("scan", *leaks, "--json")

    # unmarked; marked under another registry (other key); marked for an owner of another asset
    unmarked = root / "suspects" / "unmarked.ply"
    write_ply_mesh(unmarked, blob(seed=11).vertices, blob(seed=11).faces)
    other_cli.ok("init")
    other_cli.ok("owners", "add", "o1")
    differently_keyed = root / "suspects" / "other-registry.ply"
    other_cli.ok("embed", model, "--owner", "o1", "--out", differently_keyed)
    foreign_owner = root / "suspects" / "outsider-on-sculpture.ply"
    _mark_directly(cli.home, asset_id, "outsider", model, foreign_owner)
    record["suspects"] = (unmarked, differently_keyed, foreign_owner)
    record["scan_suspects"] = cli.sub("scan", unmarked, differently_keyed, foreign_owner,
                                      "--json")
    record["scan_one_unmarked"] = cli("scan", unmarked)

    record["verify_right"] = cli("verify", leaks[0], "--asset", asset_id, "--owner", "o1", "--json")
    record["verify_wrong"] = cli("verify", leaks[0], "--asset", asset_id, "--owner", "o2", "--json")
    record["verify_outsider"] = cli("verify", foreign_owner, "--asset", asset_id,
                                    "--owner", "outsider", "--json")

    # broken inputs
    truncated = root / "broken" / "truncated.ply"
    truncated.parent.mkdir(parents=True)
    data = (root / "out" / "o1" / model.name).read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    not_a_mesh = root / "broken" / "notes.ply"
    not_a_mesh.write_text("meeting notes, not a model\n")
    text_file = root / "broken" / "notes.txt"
    text_file.write_text("hello\n")
    record["broken"] = (truncated, not_a_mesh, text_file)
    record["scan_truncated"] = cli.sub("scan", truncated)
    record["scan_not_a_mesh"] = cli.sub("scan", not_a_mesh, "--json")
    record["scan_text"] = cli.sub("scan", text_file)
    record["scan_mixed"] = cli("scan", leaks[0], truncated, "--json")
    record["embed_truncated"] = cli.sub("embed", truncated, "--owner", "o1", "--out",
                                        root / "x.ply")
    record["scan_debug"] = cli.sub("--debug", "scan", leaks[3], "--json")
    record["no_registry"] = Cli(root / "empty-home").sub("scan", leaks[0])

    # admin commands
    record["owners_list"] = cli.ok("owners", "list", "--json").json()
    record["owners_show"] = cli.ok("owners", "show", "o3", "--json").json()
    cli.ok("owners", "list")
    record["assets_list"] = cli.ok("assets", "list", "--json").json()
    record["assets_show"] = cli.ok("assets", "show", asset_id, "--json").json()
    cli.ok("assets", "show", asset_id)
    record["audit"] = cli.ok("audit", "--limit", "3", "--json").json()
    cli.ok("audit")
    export = root / "backup.json"
    record["export"] = cli.ok("export", export, "--json").json()
    record["export_file"] = export
    restored = Cli(root / "restored-home")
    restored.ok("init")
    record["import"] = restored.ok("import", export, "--source-key-file",
                                   cli.home / "master.key", "--json").json()
    record["old_export_after_rotation"] = Cli(root / "home-after-rotation")
    record["old_export_after_rotation"].ok("init")
    record["rotate"] = cli.ok("keys", "rotate-master", "--json").json()
    record["import_old_export_after_rotation"] = record["old_export_after_rotation"].sub(
        "import", export, "--source-key-file", cli.home / "master.key")
    record["verify_after_rotation"] = cli("verify", leaks[1], "--asset", asset_id,
                                          "--owner", "o2")
    record["disable"] = cli.ok("owners", "disable", "o5", "--json").json()
    record["embed_disabled"] = cli("embed", model, "--owner", "o5", "--out", root / "y.ply")
    record["leaks"] = leaks
    return record


def _mark_directly(home: Path, asset_id: str, owner_id: str, source: Path, target: Path) -> None:
    """A copy of the asset carrying the mark of an owner who was never issued it."""
    settings = load_settings(home=home, environ={})
    repo = open_repository(settings)
    try:
        key = load_asset_key(repo, asset_id)
    finally:
        repo.close()
    document = read_mesh(source)
    analysis_mesh = weld_and_clean(document.positions, document.faces)
    analysis = api.analyze(analysis_mesh.mesh, profile=key.profile)
    marked = api.embed(analysis, key, owner_codeword(key.secret, owner_id, key.n_bits))
    document.write(target, apply_displacement(document.positions, analysis_mesh, marked.vertices))


CANDIDATE_FIELDS = {
    "asset_id", "owner_id", "bits_total", "bits_agree", "erasures", "bit_accuracy",
    "false_alarm_probability", "verdict",
}


@pytest.mark.slow
def test_init_prints_db_and_home(story) -> None:
    assert story["init"]["home"] == str(story["cli"].home)
    assert story["init"]["db"].startswith("sqlite:///")
    assert (story["cli"].home / "master.key").stat().st_mode & 0o077 == 0


@pytest.mark.slow
def test_embed_for_five_owners_writes_one_copy_each(story) -> None:
    embed = story["embed"]
    assert [e["owner_id"] for e in embed] == list(OWNERS)
    assert len({e["asset_id"] for e in embed}) == 1
    for entry in embed:
        assert {"asset_id", "owner_id", "output", "bits", "snr_db"} <= set(entry)
        assert Path(entry["output"]) == story["root"] / "out" / entry["owner_id"] / "sculpture.ply"
        assert Path(entry["output"]).is_file() and entry["bits"] == 64
    # one owner: a single object, not a list
    assert isinstance(story["other_embed"], dict)
    assert story["other_embed"]["asset_id"] != story["asset_id"]


@pytest.mark.slow
def test_scan_names_the_right_owner_after_each_attack(story) -> None:
    run = story["scan_leaks"]
    results = run.json()
    assert len(results) == len(OWNERS)
    for owner, result in zip(OWNERS, results, strict=True):
        attack = ATTACKS[owner][0]
        summary = {o: (r["verdict"], r["best"]["owner_id"], r["best"]["log10_false_alarm"])
                   for o, r in zip(OWNERS, results, strict=True)}
        assert result["verdict"] == "match", (attack, summary)
        assert result["best"]["owner_id"] == owner, attack
        assert result["best"]["asset_id"] == story["asset_id"]
        assert result["best"]["false_alarm_probability"] <= 1e-6
        assert set(result["best"]) >= CANDIDATE_FIELDS
        assert all(c["verdict"] == "no_match" for c in result["candidates"][1:]), attack
    assert run.returncode == 0, run.stderr


@pytest.mark.slow
def test_unmarked_differently_keyed_and_foreign_owner_models_are_no_match(story) -> None:
    run = story["scan_suspects"]
    assert run.returncode == 1, run.stderr
    results = run.json()
    assert [r["verdict"] for r in results] == ["no_match"] * 3
    for result in results:
        assert {"file", "verdict", "best", "candidates"} <= set(result)
        for candidate in result["candidates"]:
            assert candidate["false_alarm_probability"] > 1e-6
    assert story["scan_one_unmarked"].returncode == 1
    assert "no match" in story["scan_one_unmarked"].stdout


@pytest.mark.slow
def test_verify_tests_one_pair_with_exit_codes(story) -> None:
    right, wrong = story["verify_right"], story["verify_wrong"]
    assert right.returncode == 0 and right.json()["verdict"] == "match"
    assert wrong.returncode == 1 and wrong.json()["verdict"] == "no_match"
    assert set(right.json()) >= CANDIDATE_FIELDS
    # the foreign owner's mark is there, but a blind scan never tests an owner without a copy
    assert story["verify_outsider"].returncode == 0


def assert_one_line_error(run: Run, path: Path) -> None:
    assert run.returncode == 2, (run.args, run.stdout, run.stderr)
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert lines[0].startswith(f"meshmark: {path}: ")
    assert "Traceback" not in run.stderr and run.stdout == ""


@pytest.mark.slow
def test_truncated_and_non_mesh_files_exit_2_with_one_line(story) -> None:
    truncated, not_a_mesh, text_file = story["broken"]
    assert_one_line_error(story["scan_truncated"], truncated)
    assert_one_line_error(story["scan_not_a_mesh"], not_a_mesh)
    assert_one_line_error(story["scan_text"], text_file)
    assert_one_line_error(story["embed_truncated"], truncated)
    assert not (story["root"] / "x.ply").exists()


@pytest.mark.slow
def test_scan_of_several_files_reports_the_good_ones_and_exits_2_on_any_error(story) -> None:
    run = story["scan_mixed"]
    assert run.returncode == 2
    [result] = run.json()
    assert result["verdict"] == "match"
    assert run.stderr.strip().startswith(f"meshmark: {story['broken'][0]}: ")


@pytest.mark.slow
def test_missing_registry_is_an_error_telling_to_init(story) -> None:
    run = story["no_registry"]
    assert run.returncode == 2 and "meshmark init" in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 and "Traceback" not in run.stderr


@pytest.mark.slow
def test_admin_commands_print_records(story) -> None:
    assert [o["id"] for o in story["owners_list"]] == sorted([*OWNERS, "outsider"])
    shown = story["owners_show"]
    assert shown["email"] == "o3@example.com" and len(shown["copies"]) == 1
    assert {a["id"] for a in story["assets_list"]} == {
        story["asset_id"], story["other_embed"]["asset_id"]
    }
    assert len(story["assets_show"]["copies"]) == len(OWNERS)
    assert len(story["audit"]) == 3 and story["audit"][0]["verdict"] in ("match", "no_match")
    assert story["export"]["rows"]["asset_keys"] == 2
    assert story["import"]["added"]["assets"] == 2  # re-sealed under the other registry's key
    assert story["rotate"]["old_master_key_id"] != story["rotate"]["new_master_key_id"]
    assert story["verify_after_rotation"].returncode == 0
    # a backup made before the rotation cannot be opened with the new key: the rotation says so
    assert "meshmark export" in story["rotate"]["earlier_exports"]
    stale = story["import_old_export_after_rotation"]
    assert stale.returncode == 2 and len(stale.stderr.strip().splitlines()) == 1, stale.stderr
    assert story["disable"]["status"] == "disabled"
    assert story["embed_disabled"].returncode == 2
    assert "disabled" in story["embed_disabled"].stderr


@pytest.mark.slow
def test_keys_never_appear_in_outputs_or_logs(story) -> None:
    debug = story["scan_debug"]
    assert debug.returncode == 0 and "INFO meshmark.pipeline.scan" in debug.stderr  # logs on
    settings = load_settings(home=story["cli"].home, environ={})
    repo = open_repository(settings)
    try:
        keys = [load_asset_key(repo, a["id"]) for a in story["assets_list"]]
    finally:
        repo.close()
    master = (story["cli"].home / "master.key").read_bytes()
    secrets = [master] + [k.secret for k in keys]
    forms = set()
    for secret in secrets:
        forms |= {secret.hex(), secret.hex().upper(), base64.b64encode(secret).decode(),
                  base64.urlsafe_b64encode(secret).decode().rstrip("=")}
    forms |= {base64.b64encode(k.to_bytes()).decode()[:40] for k in keys}
    texts = [r.stdout + r.stderr for r in story["cli"].transcript + story["other_cli"].transcript]
    texts.append(story["export_file"].read_text())
    for text in texts:
        for form in forms:
            assert form not in text
    for path in (story["root"] / "out").rglob("*.ply"):
        data = path.read_bytes()
        assert not any(s in data for s in secrets)


@pytest.mark.slow
def test_demo_tells_the_whole_story_offline(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in MESHMARK_ENV}
    env["MESHMARK_DB"] = "sqlite:////nonexistent/must-not-be-used.db"
    done = subprocess.run(
        [sys.executable, "-m", "meshmark.pipeline.cli", "demo", "--json", "--home",
         str(tmp_path / "demo")],
        env=env, capture_output=True, text=True, timeout=120,
    )
    report = json.loads(done.stdout)
    assert report["unmarked_scan"]["verdict"] == "no_match"
    assert [c["owner_id"] for c in report["copies"]] == ["alice", "bob", "carol"]
    assert report["seconds"] < 60
    assert done.returncode == 0 and report["ok"], report["leak_scan"]["best"]
    assert report["named_owner"] == "bob"
    assert report["leak_scan"]["best"]["false_alarm_probability"] <= 1e-6


# ------------------------------------------------------------------ settings


def test_settings_defaults(tmp_path: Path) -> None:
    settings = load_settings(environ={"MESHMARK_HOME": str(tmp_path)})
    assert settings.home == tmp_path
    assert settings.db_url == f"sqlite:///{tmp_path.resolve() / 'registry.db'}"
    assert (settings.profile, settings.n_bits, settings.target_snr_db) == ("robust", 64, 60.0)
    assert (settings.match_threshold, settings.shortlist_k) == (1e-6, 16)
    assert (settings.stability_seconds, settings.executor) == (5.0, "inprocess")
    assert settings.archive_dir == tmp_path / "archive"
    assert load_settings(environ={}).home == Path("~/.meshmark").expanduser()


def test_settings_precedence_flags_over_env_over_file_over_defaults(tmp_path: Path) -> None:
    (tmp_path / "meshmark.toml").write_text(
        'db = "sqlite:///from-file.db"\nn_bits = 128\nmatch_threshold = 1e-9\n'
        '[daemon]\nworkers = 7\narchive = "/srv/archive"\n'
    )
    env = {"MESHMARK_HOME": str(tmp_path)}
    from_file = load_settings(environ=env)
    assert from_file.db_url == "sqlite:///from-file.db"
    assert (from_file.n_bits, from_file.match_threshold, from_file.workers) == (128, 1e-9, 7)
    assert from_file.archive_dir == Path("/srv/archive")
    assert from_file.shortlist_k == 16  # untouched: default
    from_env = load_settings(environ={**env, "MESHMARK_DB": "sqlite:///from-env.db"})
    assert from_env.db_url == "sqlite:///from-env.db" and from_env.n_bits == 128
    from_flags = load_settings(
        db_url="sqlite:///from-flag.db", n_bits=64,
        environ={**env, "MESHMARK_DB": "sqlite:///from-env.db"},
    )
    assert (from_flags.db_url, from_flags.n_bits) == ("sqlite:///from-flag.db", 64)
    other_home = tmp_path / "elsewhere"
    assert load_settings(home=other_home, environ=env).home == other_home  # flag over env


def test_settings_config_file_from_environment_and_errors(tmp_path: Path) -> None:
    config = tmp_path / "custom.toml"
    config.write_text("shortlist_k = 4\n")
    settings = load_settings(
        environ={"MESHMARK_HOME": str(tmp_path), "MESHMARK_CONFIG": str(config)}
    )
    assert settings.shortlist_k == 4 and settings.config_file == config
    with pytest.raises(ConfigError, match="not found"):
        load_settings(environ={"MESHMARK_CONFIG": str(tmp_path / "missing.toml")})
    for text, message in [
        ("shortlist = 4\n", "unknown config key 'shortlist'"),
        ("[daemon]\nexecutor = 'threads'\n", "executor must be one of"),
        ("n_bits = 'many'\n", "must be int"),
        ("n_bits = [\n", "cannot read config"),
    ]:
        config.write_text(text)
        with pytest.raises(ConfigError, match=message) as caught:
            load_settings(config_file=config, environ={})
        assert str(config) in str(caught.value) or "executor" in str(caught.value)


def test_global_db_flag_reaches_the_commands(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in MESHMARK_ENV}
    db = tmp_path / "elsewhere.db"
    done = subprocess.run(
        [sys.executable, "-m", "meshmark.pipeline.cli", "--home", str(tmp_path / "h"),
         "--db", f"sqlite:///{db}", "init", "--json"],
        env=env, capture_output=True, text=True, timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == {
        "db": f"sqlite:///{db}", "home": str(tmp_path / "h"),
        "master_key_id": json.loads(done.stdout)["master_key_id"],
    }
    assert db.is_file()

