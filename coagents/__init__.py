"""Coagent networks in PyTorch (Thomas & Barto, "Conjugate Markov Decision Processes", 2011)."""

from coagents.apca import APCASchedule

__all__ = ["APCASchedule"]
__version__ = "0.1.0"
