"""Shared building blocks of sb3-driqn."""
