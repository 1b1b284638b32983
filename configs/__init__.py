"""The shipped experiment configs, installed as the package ``hil_configs``.

pyproject.toml maps this folder to ``hil_configs`` (``package-dir``) and ships its ``*.yaml``
as package data; ``hil.config.CONFIG_DIR`` finds them through :mod:`importlib.resources`,
in a checkout (editable install) and from the wheel alike.
"""
