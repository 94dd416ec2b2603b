"""``kilnd router``: a Zenoh router for the plant network, with its own liveliness and statistics
on the bus. Kiln PCs, the historian, dashboards and OPC UA gateways connect to it.

- :mod:`kilnd.apps.router.stats`  the statistics object from what the session sees (pure)
- :mod:`kilnd.apps.router.main`   the command line and the running router
"""
