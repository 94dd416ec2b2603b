"""The OPC UA security policies kilnd speaks, by the names configs and options use.

One table for both ends: the OPC UA gateway (a server, kilnd.apps.opcua.security) and the
shell scanner's client (drivers/scanner/opcua.py). The value is the policy's name in the OPC UA
specification, which is also how asyncua names it
(``SecurityPolicyType.<name>_SignAndEncrypt``, ``security_policies.SecurityPolicy<name>``).
Every policy is used with SignAndEncrypt only: Sign alone would put every value on the wire in
clear. Basic128Rsa15 and Basic256 are deprecated (SHA-1) and left out.
"""

from __future__ import annotations

from typing import Literal

__all__ = ["DEFAULT_POLICIES", "POLICY_NAMES", "PolicyName"]

POLICY_NAMES: dict[str, str] = {
    "basic256sha256": "Basic256Sha256",
    "aes128sha256rsaoaep": "Aes128Sha256RsaOaep",
    "aes256sha256rsapss": "Aes256Sha256RsaPss",
}
DEFAULT_POLICIES = tuple(POLICY_NAMES)  # what the gateway offers unless told otherwise
PolicyName = Literal[  # the keys of POLICY_NAMES (a test holds them equal)
    "basic256sha256", "aes128sha256rsaoaep", "aes256sha256rsapss"
]
