"""``kilnd opcua``: an OPC UA server that mirrors the Zenoh bus for a DCS or a historian.

A separate process from the daemon (a Zenoh subscriber, like ``kilnd tail``): every published
signal becomes an OPC UA variable, and the few permitted writes (drive speed setpoint, drive mode,
alarm acknowledge) are forwarded to the daemon as bus commands, whose reply decides the write's
status code. Modules:

- :mod:`kilnd.apps.opcua.mapping`  bus keys -> browse paths, NodeIds, engineering units, status codes
- :mod:`kilnd.apps.opcua.space`    building and updating the address space on the asyncua server
- :mod:`kilnd.apps.opcua.writes`   the write interceptor: role check, forward, reply -> StatusCode
- :mod:`kilnd.apps.opcua.bridge`   the Zenoh side: coalescing inbox, asynchronous command queries
- :mod:`kilnd.apps.opcua.users`    the users file (salted scrypt hashes, roles) and the user manager
- :mod:`kilnd.apps.opcua.security` application certificate, trust list, security policies
- :mod:`kilnd.apps.opcua.gateway`  the command line and the serving loop

Needs the ``opcua`` extra (``pip install -e '.[opcua]'``): asyncua is imported only here.
"""
