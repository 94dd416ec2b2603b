"""The configs kilnd ships, installed as package data ``kilnd.configs`` (this directory in a
checkout). Find them with :mod:`kilnd.config.examples`; copy one for a site with ``kilnd init``."""
