"""CLI commands of the live view: ``softmpc bench live`` (defined in app.live.bench)."""

from __future__ import annotations

from app.live.bench import register

__all__ = ["register"]
