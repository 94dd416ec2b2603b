"""The one registry that turns the config's backend name into hardware.

The core never imports a backend module directly (an import-linter contract checks that): the
registry names each backend's factory as 'module:function', loaded on demand. A factory takes
the validated config and returns an object with `hardware(task, inputs, outputs)`.
"""

from __future__ import annotations

import importlib

REGISTRY: dict[str, str] = {
    "sim": "sim_hardware.inprocess:create",  # the simulated kiln, in-process
    "hardware": "drivers.registry:create",  # each device through its configured transport
}


class BackendError(Exception):
    pass


def load_backend(cfg):
    kind = cfg.backend.kind
    target = REGISTRY.get(kind, kind if ":" in kind else None)
    if target is None:
        known = ", ".join(sorted(REGISTRY))
        raise BackendError(f"backend.kind: unknown backend '{kind}' (known: {known}, or 'module:function')")
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise BackendError(f"backend '{kind}': cannot import {module_name}: {exc}") from None
    factory = getattr(module, attr, None)
    if factory is None:
        raise BackendError(f"backend '{kind}': {module_name} has no '{attr}'")
    return factory(cfg)
