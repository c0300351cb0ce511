"""All parameters of simppi in one validated configuration: frozen dataclasses, a TOML file, flag overrides.

One file configures both sides; each side reads the tables it owns. A value is validated where it is defined
(``__post_init__``), and a bad one raises :class:`~shared.errors.ConfigError` naming the dotted field and what
would be valid, before anything moves. One module per owner:

    shared/config/model.py    [model]            both sides: the arm, its controlled frame and limit set
    shared/config/mppi.py     [mppi] [horizon]   solver: samples, steps, noise, temperature (Algorithm 2, eq. 24-27);
                                                 [mppi.informed] [mppi.goal_ik] [mppi.kernels] its sub-tables
    shared/config/cost.py     [cost.*]           solver: tracking eq. 28, damping eq. 29, limits eq. 31-33,
                                                 self-collision eq. 34, manipulability eq. 35, centering eq. 36-37,
                                                 obstacles and self-distance (not in the paper)
    shared/config/server.py   [server]           solver process: endpoint, device, budget, CURVE keys, faults
    shared/config/robot.py    [robot] [law]      robot process: loop, deadlines, watchdog, keys; eq. 39-40
    shared/config/safety.py   [brake] [safety]   robot: braking, the envelope; [plant] [franka]: what it drives
    shared/config/whole.py    Config             the tables together and the checks that span them
    shared/config/loader.py   load_config        defaults, a TOML file, overrides
    shared/config/presets.py  PAPER_SETTINGS ... the presets, shared/presets/*.toml, as overrides
    shared/config/checks.py                      the validation helpers

Overrides are ``section.field=value`` strings, the value in TOML syntax (``mppi.samples=256``,
``mppi.sigma=[1,1,1,1,2,2,2]``, ``law.form="integrated_reference"``).
"""

from shared.config.checks import AUTH_MODES, AUTO_OFF_ON, IPC_PATH_MAX, NJ, check_vector
from shared.config.cost import (CenteringCost, CollisionCost, CostConfig, DampingCost, LimitCost, ManipulabilityCost,
                                SelfCollisionCost, SelfDistanceCost, TRACKING_FORMS, TrackingCost)
from shared.config.loader import load_config, parse_override, read_toml
from shared.config.model import ModelConfig
from shared.config.mppi import (FUSIONS, MOVED_KEYS, PRECISIONS, SAMPLING_METHODS, SPLINE_KNOTS, GoalIKConfig,
                                HorizonConfig, InformedConfig, KernelsConfig, MPPIConfig)
from shared.config.presets import (PAPER_SETTINGS, PLANAR_DEFAULTS, PRESETS_DIR, STORM_LIKE, planar_config,
                                   preset, preset_names, preset_path)
from shared.config.robot import SCHEMES, LawConfig, RobotConfig, check_law_stability
from shared.config.safety import BrakeConfig, FrankaConfig, PlantConfig, SafetyConfig
from shared.config.server import ServerConfig
from shared.config.whole import Config
from shared.errors import ConfigError, known_keys

__all__ = [
    "AUTH_MODES", "AUTO_OFF_ON", "FUSIONS", "IPC_PATH_MAX", "MOVED_KEYS", "NJ", "PAPER_SETTINGS", "PLANAR_DEFAULTS",
    "PRECISIONS", "PRESETS_DIR", "SAMPLING_METHODS", "SCHEMES", "SPLINE_KNOTS", "STORM_LIKE", "TRACKING_FORMS",
    "BrakeConfig", "CenteringCost", "CollisionCost", "Config", "ConfigError", "CostConfig", "DampingCost",
    "FrankaConfig", "GoalIKConfig", "HorizonConfig", "InformedConfig", "KernelsConfig", "LawConfig", "LimitCost",
    "MPPIConfig", "ManipulabilityCost", "ModelConfig", "PlantConfig", "RobotConfig", "SafetyConfig",
    "SelfCollisionCost", "SelfDistanceCost", "ServerConfig", "TrackingCost", "check_law_stability", "check_vector",
    "known_keys", "load_config", "parse_override", "planar_config", "preset", "preset_names", "preset_path", "read_toml"
]
