"""Interop with other codebases; ``openpcdet`` covers OpenPCDet and its forks (docs/plugins.md)."""
from .openpcdet import register_from_openpcdet, register_into

__all__ = ['register_into', 'register_from_openpcdet']
