"""[model]: the robot model both sides use (read by both)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from shared.arms import arms, register_arm_file
from shared.config.checks import _check_choice
from shared.errors import ConfigError


@dataclass(frozen=True)
class ModelConfig:
    """The robot model both sides use."""

    # an arm of shared.arms.arms: "fr3" and "ur5" (the shipped arm files shared/arms/fr3.toml, ur5.toml),
    # "planar2" (the 2-DoF planar arm of the paper's Table II, shared/arms/planar.py;
    # shared.config.planar_config gives a complete configuration for it), or the name of model.arm's file
    robot: str = "fr3"
    # an arm file (TOML, shared/arms/arm_file.py, docs/arms.md): read, checked and registered under its name, which
    # model.robot then is; "" = none (model.robot names a shipped arm)
    arm: str = ""
    # controlled frame; "" = the arm's default (the FR3's flange panda_link8, docs/paper_readings.md)
    frame: str = ""
    # the arm's limit set; "" = its default (the FR3's "fr3": robot system < 5.9.0; "fr3_wide": >= 5.9.0)
    limits: str = ""

    @property
    def dof(self) -> int:
        return arms[self.robot].dof

    def __post_init__(self) -> None:
        if not isinstance(self.arm, str):
            raise ConfigError("model.arm", self.arm, "the path of an arm file (TOML), or \"\" for none")
        if self.arm:
            path = str(Path(self.arm).expanduser().resolve())
            name = register_arm_file(path).name
            object.__setattr__(self, "arm", path)
            if self.robot != name:
                raise ConfigError("model.robot", self.robot, f"{name!r}, the name of model.arm's file {self.arm} "
                                  "(or leave model.robot out)")
        _check_choice("model", "robot", self.robot, arms)
        arm = arms[self.robot]
        if not isinstance(self.frame, str):
            raise ConfigError("model.frame", self.frame, f"the name of a frame of the {self.robot} model, or \"\" "
                              "for its default")
        object.__setattr__(self, "frame", self.frame or arm.frame)
        if not isinstance(self.limits, str):
            raise ConfigError("model.limits", self.limits, f"one of {arm.limit_sets} (model.robot = "
                              f"{self.robot!r}), or \"\" for {arm.limit_sets[0]!r}")
        object.__setattr__(self, "limits", self.limits or arm.limit_sets[0])
        _check_choice("model", "limits", self.limits, arm.limit_sets)

