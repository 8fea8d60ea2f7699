"""Declarative experiments: TOML files, validated configs, metrics, the batch runner and CLI."""
