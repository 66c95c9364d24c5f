"""D-MARL exploration world: config, maps, dynamics, sensing, communication, rewards, metrics, envs."""

from dmarl_core.config import ConfigError, EnvConfig, RewardConstants

__all__ = ["ConfigError", "EnvConfig", "RewardConstants"]
__version__ = "0.1.0"
