"""Adapters from bicl environments to other ecosystems (PettingZoo)."""
