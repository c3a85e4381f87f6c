"""Shipped configuration files (rigs, bodies, scenarios, solver settings).

This folder is installed as the package ``graphmocap.configs`` so that the defaults are found after
``pip install .``; see :func:`graphmocap.io.configs.config_path`.
"""
