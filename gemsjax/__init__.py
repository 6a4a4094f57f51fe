"""gemsjax: GEMS (Genetic Multi-agent Self-play) and its baselines, jitted in JAX."""

from gemsjax.agent import Agent, load_agent
from gemsjax.config import PPOConfig, TrainConfig

__all__ = ["Agent", "PPOConfig", "TrainConfig", "load_agent"]
