"""Package discovery: every package under laptraj/, and cli/ installed as laptraj_cli.

The project's metadata is in pyproject.toml; only the package list is here,
because pyproject.toml cannot combine automatic discovery with the
``laptraj_cli = cli`` mapping.
"""

from setuptools import find_packages, setup

setup(
    packages=[
        *find_packages(include=["laptraj", "laptraj.*"]),
        "laptraj_cli",
        *(f"laptraj_cli.{name}" for name in find_packages("cli")),
    ],
)
