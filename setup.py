# The project is declared in pyproject.toml; this file only maps the repository's config/
# directory into the package as kilnd.configs (the shipped configs, found through
# importlib.resources), which pyproject's package discovery cannot express.
from setuptools import find_namespace_packages, setup

setup(
    packages=find_namespace_packages(include=["kilnd*", "drivers*", "sim_hardware*"]) + ["kilnd.configs"],
    package_dir={"kilnd.configs": "config"},
)
