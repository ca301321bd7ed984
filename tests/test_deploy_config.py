"""The example configuration shipped in deploy/ loads as the settings a user would get from it."""

from pathlib import Path

from meshmark.pipeline.config import load_settings

EXAMPLE = Path(__file__).resolve().parents[1] / "deploy" / "meshmark.toml"


def test_the_example_config_loads_with_its_values(tmp_path: Path) -> None:
    settings = load_settings(config_file=EXAMPLE, home=tmp_path, environ={})
    assert settings.n_bits == 256
    assert settings.modulation == "antipodal"
    assert settings.db_url.startswith("postgresql")
