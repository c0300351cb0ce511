"""The whole configuration: one table per owner, and the checks that span tables."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from shared.arms import arms
from shared.config.cost import CostConfig
from shared.config.model import ModelConfig
from shared.config.mppi import HorizonConfig, MPPIConfig
from shared.config.robot import LawConfig, RobotConfig, check_law_stability
from shared.config.safety import BrakeConfig, FrankaConfig, PlantConfig, SafetyConfig
from shared.config.server import ServerConfig
from shared.errors import ConfigError


@dataclass(frozen=True)
class Config:
    """The whole configuration."""

    model: ModelConfig = field(default_factory=ModelConfig)
    mppi: MPPIConfig = field(default_factory=MPPIConfig)
    horizon: HorizonConfig = field(default_factory=HorizonConfig)
    cost: CostConfig = field(default_factory=CostConfig)
    server: ServerConfig = field(default_factory=ServerConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    law: LawConfig = field(default_factory=LawConfig)
    brake: BrakeConfig = field(default_factory=BrakeConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    franka: FrankaConfig = field(default_factory=FrankaConfig)

    def __post_init__(self) -> None:
        dof = self.model.dof
        for section, name in (("mppi", "sigma"), ("mppi", "sigma_long"), ("mppi", "control_cost"),
                              ("robot", "start_q"), ("plant", "damping"), ("plant", "armature"),
                              ("plant", "frictionloss")):
            value = getattr(getattr(self, section), name)
            if section == "plant" and not isinstance(value, tuple):
                continue  # one number, or the arm's
            if len(value) != dof:
                raise ConfigError(f"{section}.{name}", value, f"a list of {dof} finite numbers, one per joint of "
                                  f"model.robot = {self.model.robot!r}")
        self._check_shared_meanings()
        own = None
        for name in ("damping", "armature", "frictionloss"):  # unset: the arm's own, stated in the configuration
            if getattr(self.plant, name) is None:
                own = own or arms[self.model.robot].plant_dynamics()
                object.__setattr__(self, "plant", dataclasses.replace(self.plant, **{name: own[name]}))
        if self.law.kv is None:  # eq. 40 as written realises the reference acceleration only with kv * period = 1
            object.__setattr__(self, "law", dataclasses.replace(self.law, kv=1.0 / self.robot.period_s))
        self._check_start_q()
        check_law_stability(self.law, self.robot.period_s)

    def _check_shared_meanings(self) -> None:
        """Fields of two owners that describe one thing, checked together: the control period (the solver's first
        segment steps by the robot's tick, eq. 16's dt1: mppi.dt1_s = robot.period_s) and the acceleration bound (the
        robot's envelope clamps every reference acceleration to safety.ddq_max, so a u* clamp above it would score
        motions the robot cuts: mppi.ddq_max <= safety.ddq_max; a lower one is a stricter planner)."""
        if self.mppi.dt1_s != self.robot.period_s:
            raise ConfigError("mppi.dt1_s", self.mppi.dt1_s, f"robot.period_s = {self.robot.period_s!r}, the control "
                              "period the first segment steps by (set both; mppi.slow_step_factor plans with "
                              "longer fine steps)")
        if self.mppi.ddq_max > self.safety.ddq_max:
            raise ConfigError("mppi.ddq_max", self.mppi.ddq_max, f"at most safety.ddq_max = {self.safety.ddq_max!r}, "
                              "the robot's clamp of every reference acceleration (raise both)")

    def _check_start_q(self) -> None:
        """robot.start_q inside the model's joint limits: a start outside them would be a violation from tick 0."""
        lim = arms[self.model.robot].limits(self.model.limits)
        q = self.robot.start_q
        outside = [i for i, v in enumerate(q) if not lim.lower_rad[i] <= v <= lim.upper_rad[i]]
        if outside:
            i = outside[0]
            raise ConfigError("robot.start_q", q, f"a configuration inside the joint limits of model.limits = "
                              f"{self.model.limits!r} (joint {i + 1}: {q[i]} is outside [{lim.lower_rad[i]:.4f}, "
                              f"{lim.upper_rad[i]:.4f}] rad)")

