"""Configuration: TOML files validated by pydantic models; unknown keys are errors."""

from kilnd.config.load import DEFAULT_CONFIG, ConfigError, load_config, parse_config
from kilnd.config.root import KilndConfig

__all__ = ["DEFAULT_CONFIG", "ConfigError", "KilndConfig", "load_config", "parse_config"]
