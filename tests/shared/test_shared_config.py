from dataclasses import dataclass, field

import pytest

from cvarl.shared.config import from_mapping, load_toml, to_mapping
from cvarl.shared.errors import ConfigError


@dataclass(frozen=True, kw_only=True)
class Inner:
    fps: int = 30

    def __post_init__(self) -> None:
        if self.fps <= 0:
            raise ConfigError(f"camera.fps: expected > 0, got {self.fps}")


@dataclass(frozen=True, kw_only=True)
class Outer:
    name: str = "r1"
    camera: Inner = field(default_factory=Inner)
    sizes: tuple[int, ...] = (1, 2)


def test_nested_tables_and_lists(tmp_path):
    path = tmp_path / "robot.toml"
    path.write_text('name = "r7"\nsizes = [3, 4]\n[camera]\nfps = 15\n')
    config = load_toml(path, Outer)
    assert config == Outer(name="r7", camera=Inner(fps=15), sizes=(3, 4))
    assert to_mapping(config)["camera"] == {"fps": 15}


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"nmae": "x"}, r"unknown config key\(s\) nmae"),
        ({"camera": {"fsp": 1}}, r"unknown config key\(s\) camera\.fsp"),
        ({"camera": 3}, r"camera: expected a table"),
        ({"camera": {"fps": 0}}, r"camera\.fps: expected > 0, got 0"),
    ],
)
def test_bad_config_names_the_key(data, message):
    with pytest.raises(ConfigError, match=message):
        from_mapping(Outer, data)


def test_invalid_toml_is_a_config_error(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("name = \n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_toml(path, Outer)
