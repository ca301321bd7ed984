"""meshmark's settings: one typed object, loaded in one place.

Precedence, highest first: command-line flags > environment > TOML config file > defaults.

Environment
-----------
``MESHMARK_HOME``
    Home directory: the master key file, the default SQLite registry and the config file live
    here. Default ``~/.meshmark``.
``MESHMARK_DB``
    SQLAlchemy URL of the registry (``sqlite:///...`` or ``postgresql+psycopg://...``).
    Default: ``sqlite:///<home>/registry.db``.
``MESHMARK_MASTER_KEY``
    The master key, base64 (32 bytes), instead of ``<home>/master.key``. Read by
    :mod:`meshmark.db.crypto` only, never copied into the settings, never logged.
``MESHMARK_CONFIG``
    Path of the TOML config file. Default ``<home>/meshmark.toml`` (optional; missing is fine,
    unless named explicitly).

TOML file
---------
Top-level keys: ``db``, ``profile``, ``n_bits``, ``target_snr_db``, ``modulation``,
``match_threshold``, ``shortlist_k``, ``report_candidates``, ``asset_roots``, ``max_vertices``,
``max_faces``. A
``[daemon]`` table:
``stability_seconds``, ``archive``, ``quarantine``, ``executor`` (``"inprocess"`` or
``"celery"``), ``broker_url``, ``workers``.
Relative folder paths are relative to the home directory. Unknown keys are an error, so a typo
never silently falls back to a default. The home itself cannot be set in the file (the file is
found through the home).

Fields
------
``profile`` embedding profile of new assets (``robust``); ``n_bits`` payload length of new assets
(64); ``target_snr_db`` embedding strength as the SNR of the marked copy (60 dB);
``modulation`` how a new robust asset's key moves its cells (``informed.DEFAULT``; ``"qim"`` writes
the schema 4 keys a meshmark before schema 5 still reads, ``"antipodal"`` the schema 5 keys that
read noisier copies: bench/robustness/ANTIPODAL_DEFAULT.md; an existing asset keeps its key's);
``match_threshold`` a scan says ``match`` iff the false-alarm probability is at most this (1e-6);
``shortlist_k`` assets tested per scan, nearest by shape signature (16); ``report_candidates`` how
many candidates a scan reports (10); daemon: ``stability_seconds`` (5) a dropped file must stay
unchanged this long before it is taken, ``archive_dir`` / ``quarantine_dir`` (``<home>/archive``,
``<home>/quarantine``) where processed and refused inputs go, ``executor``, ``broker_url``
(Celery broker, e.g. ``redis://127.0.0.1:6379/0``), ``workers`` (in-process pool size, 2);
``asset_roots`` (none) folders besides an input's own folder tree that its side files (OBJ
materials and textures, glTF buffers and images) may come from (see
:mod:`meshmark.plugins.formats.safety`); ``max_vertices`` / ``max_faces`` (20,000,000 each) the
largest mesh any reader accepts (a file declaring more is refused before it is parsed).
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from meshmark.db.database import default_url
from meshmark.pipeline.errors import ConfigError

ENV_HOME = "MESHMARK_HOME"
ENV_DB = "MESHMARK_DB"
ENV_MASTER_KEY = "MESHMARK_MASTER_KEY"
ENV_CONFIG = "MESHMARK_CONFIG"
CONFIG_FILE_NAME = "meshmark.toml"
DEFAULT_HOME = "~/.meshmark"
EXECUTORS = ("inprocess", "celery")
# The ranges --snr / --bits (and the settings) accept: below 20 dB a copy is visibly deformed,
# above 100 dB the move is below what float32 / 6-decimal files keep; fewer than 8 bits cannot
# name an owner reliably, more than 4096 is beyond what a mesh's cells carry.
MIN_SNR_DB, MAX_SNR_DB = 20.0, 100.0
MIN_N_BITS, MAX_N_BITS = 8, 4096
# core.robust.informed's MODULATIONS and DEFAULT, spelled out so that loading the settings does
# not import the robust profile (tests/test_config.py checks they agree)
MODULATIONS = ("qim", "antipodal")
DEFAULT_MODULATION = "antipodal"


@dataclass(frozen=True)
class Settings:
    """Everything a meshmark process is configured with (no secrets: see module docstring)."""

    home: Path
    db_url: str
    config_file: Path | None = None
    profile: str = "robust"
    n_bits: int = 64
    target_snr_db: float = 60.0
    modulation: str = DEFAULT_MODULATION
    match_threshold: float = 1e-6
    shortlist_k: int = 16
    report_candidates: int = 10
    stability_seconds: float = 5.0
    archive_dir: Path = field(default=Path("archive"))
    quarantine_dir: Path = field(default=Path("quarantine"))
    executor: str = "inprocess"
    broker_url: str | None = None
    workers: int = 2
    asset_roots: tuple[Path, ...] = ()
    max_vertices: int = 20_000_000
    max_faces: int = 20_000_000

    def with_overrides(self, **overrides: Any) -> Settings:
        """A copy with some fields replaced (``None`` values ignored), validated again."""
        return _validated(replace(self, **{k: v for k, v in overrides.items() if v is not None}))


# TOML key -> Settings field, per table ("" is the top level).
_TOML_KEYS: dict[str, dict[str, str]] = {
    "": {
        "db": "db_url",
        "profile": "profile",
        "n_bits": "n_bits",
        "target_snr_db": "target_snr_db",
        "modulation": "modulation",
        "match_threshold": "match_threshold",
        "shortlist_k": "shortlist_k",
        "report_candidates": "report_candidates",
        "asset_roots": "asset_roots",
        "max_vertices": "max_vertices",
        "max_faces": "max_faces",
    },
    "daemon": {
        "stability_seconds": "stability_seconds",
        "archive": "archive_dir",
        "quarantine": "quarantine_dir",
        "executor": "executor",
        "broker_url": "broker_url",
        "workers": "workers",
    },
}
_FIELD_TYPES: dict[str, tuple[type, ...]] = {
    "db_url": (str,),
    "profile": (str,),
    "n_bits": (int,),
    "target_snr_db": (int, float),
    "modulation": (str,),
    "match_threshold": (int, float),
    "shortlist_k": (int,),
    "report_candidates": (int,),
    "stability_seconds": (int, float),
    "archive_dir": (str,),
    "quarantine_dir": (str,),
    "executor": (str,),
    "broker_url": (str,),
    "workers": (int,),
    "asset_roots": (list,),
    "max_vertices": (int,),
    "max_faces": (int,),
}


def load_settings(
    *,
    home: str | Path | None = None,
    db_url: str | None = None,
    config_file: str | Path | None = None,
    environ: Mapping[str, str] | None = None,
    **overrides: Any,
) -> Settings:
    """Resolve the settings: flags (these arguments) > environment > TOML file > defaults.

    ``overrides`` are further flag values by field name (``n_bits=128``); ``None`` means "not
    given on the command line".
    """
    env = os.environ if environ is None else environ
    home_path = Path(home or env.get(ENV_HOME) or DEFAULT_HOME).expanduser()
    explicit_config = config_file or env.get(ENV_CONFIG)
    path = Path(explicit_config).expanduser() if explicit_config else home_path / CONFIG_FILE_NAME
    from_file = _read_toml(path, required=bool(explicit_config))
    values: dict[str, Any] = dict(from_file)
    if env.get(ENV_DB):
        values["db_url"] = env[ENV_DB]
    if db_url:
        values["db_url"] = db_url
    values.update({k: v for k, v in overrides.items() if v is not None})
    unknown = set(values) - {f.name for f in fields(Settings)}
    if unknown:
        raise ConfigError(f"unknown setting(s): {', '.join(sorted(unknown))}")
    values.setdefault("db_url", default_url(home_path))
    settings = Settings(
        home=home_path, config_file=path if path.is_file() else None, **values
    )
    return _validated(settings)


def _read_toml(path: Path, *, required: bool) -> dict[str, Any]:
    """Settings fields from a TOML file; a missing default file is simply no settings."""
    if not path.is_file():
        if required:
            raise ConfigError("config file not found", str(path))
        return {}
    try:
        document = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"cannot read config: {' '.join(str(exc).split())}", str(path)) from None
    values: dict[str, Any] = {}
    for key, value in document.items():
        items: list[tuple[str, Any]]
        if isinstance(value, dict) and key in _TOML_KEYS and key != "":
            table, items = key, list(value.items())
        else:
            table, items = "", [(key, value)]
        for name, item in items:
            target = _TOML_KEYS[table].get(name)
            if target is None:
                where = f"[{table}] " if table else ""
                raise ConfigError(f"unknown config key {where}{name!r}", str(path))
            allowed = _FIELD_TYPES[target]
            if isinstance(item, bool) or not isinstance(item, allowed):
                raise ConfigError(
                    f"config key {name!r} must be {' or '.join(t.__name__ for t in allowed)}",
                    str(path),
                )
            if target == "asset_roots":
                if not isinstance(item, list) or not all(isinstance(root, str) for root in item):
                    raise ConfigError("config key 'asset_roots' must be a list of folders",
                                      str(path))
                item = tuple(item)
            values[target] = item
    return values


def check_snr_db(value: float, source: str | None = None) -> float:
    """``value`` if it is a finite SNR in [MIN_SNR_DB, MAX_SNR_DB]; a ConfigError otherwise."""
    snr = float(value)
    if not math.isfinite(snr) or not MIN_SNR_DB <= snr <= MAX_SNR_DB:
        raise ConfigError(
            f"target SNR must be {MIN_SNR_DB:g}-{MAX_SNR_DB:g} dB, got {value!r}", source
        )
    return snr


def check_n_bits(value: int, source: str | None = None) -> int:
    """``value`` if it is a payload length in [MIN_N_BITS, MAX_N_BITS]; a ConfigError otherwise."""
    if isinstance(value, bool) or int(value) != value or not MIN_N_BITS <= value <= MAX_N_BITS:
        raise ConfigError(f"payload bits must be {MIN_N_BITS}-{MAX_N_BITS}, got {value!r}", source)
    return int(value)


def _validated(settings: Settings) -> Settings:
    """Normalise types and paths; reject values no command could work with."""
    home = Path(settings.home).expanduser()

    def under_home(folder: Path | str) -> Path:
        folder = Path(folder).expanduser()
        return folder if folder.is_absolute() else home / folder

    checked = replace(
        settings,
        home=home,
        n_bits=int(settings.n_bits),
        target_snr_db=float(settings.target_snr_db),
        match_threshold=float(settings.match_threshold),
        shortlist_k=int(settings.shortlist_k),
        report_candidates=int(settings.report_candidates),
        stability_seconds=float(settings.stability_seconds),
        archive_dir=under_home(settings.archive_dir),
        quarantine_dir=under_home(settings.quarantine_dir),
        workers=int(settings.workers),
        asset_roots=tuple(under_home(p) for p in settings.asset_roots),
        max_vertices=int(settings.max_vertices),
        max_faces=int(settings.max_faces),
    )
    source = str(checked.config_file) if checked.config_file else None
    check_n_bits(checked.n_bits, source)
    check_snr_db(checked.target_snr_db, source)
    if checked.modulation not in MODULATIONS:
        raise ConfigError(f"modulation must be one of {', '.join(MODULATIONS)}, got "
                          f"{checked.modulation!r}", source)  # fmt: skip
    if not 0.0 < checked.match_threshold < 1.0:
        raise ConfigError(
            f"match_threshold must be in (0, 1), got {checked.match_threshold}", source
        )
    if checked.shortlist_k < 1 or checked.report_candidates < 1 or checked.workers < 1:
        raise ConfigError("shortlist_k, report_candidates and workers must be >= 1", source)
    if checked.max_vertices < 1 or checked.max_faces < 1:
        raise ConfigError("max_vertices and max_faces must be >= 1", source)
    if checked.executor not in EXECUTORS:
        raise ConfigError(
            f"executor must be one of {', '.join(EXECUTORS)}, got {checked.executor!r}", source
        )
    return checked
