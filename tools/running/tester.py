"""A UDS tester: udsoncan's ``Client`` over can-isotp on any python-can bus, with the TCU's identifiers.

:func:`open_tester` gives a connected ``udsoncan.client.Client`` whose
configuration comes from the identifier file (``dbc/diagnostics.toml``,
:mod:`shiftbench.dbc.diagnostics`): the request and response IDs, a codec per
DID, the SecurityAccess algorithm and secret, the freeze frame's DIDs.  It talks
to the TCU of a lockstep or real-time bench (through its hub, or the in-process
bus of a test) and to any UDS server on a real bus that uses the same IDs.
Failures are :class:`~shiftbench.errors.BusError` (no response) and
:class:`~shiftbench.errors.UsageError` (a negative response, with its NRC name).
"""
from __future__ import annotations

import contextlib

import isotp
import udsoncan
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection
from udsoncan.exceptions import NegativeResponseException, TimeoutException, UnexpectedResponseException

from ...dbc.diagnostics import DataIdentifier, Identifiers, identifiers, security_key
from ...errors import BusError, UsageError

__all__ = ["open_tester", "client_config", "tester_errors", "TESTER_ISOTP_PARAMS"]

#: the tester's can-isotp parameters: classic CAN, padded, no flow-control pauses asked of the TCU
TESTER_ISOTP_PARAMS = {"tx_data_length": 8, "tx_padding": 0xCC, "blocksize": 0, "stmin": 0}


class _Codec(udsoncan.DidCodec):
    """udsoncan's codec of one DID of the identifier file."""

    def __init__(self, did: DataIdentifier):
        self.did = did

    def encode(self, value):
        return self.did.encode(value)

    def decode(self, data):
        return self.did.decode(bytes(data))

    def __len__(self):
        return self.did.length


def client_config(ids: Identifiers, timeout: float = 2.0) -> dict:
    """udsoncan client configuration of ``ids`` (``timeout``: s for each response)."""
    config = dict(udsoncan.configs.default_client_config)
    config.update({
        "data_identifiers": {did: _Codec(d) for did, d in ids.dids.items()},
        "security_algo": lambda level, seed, params: security_key(ids, seed),
        "dtc_snapshot_did_size": 2,
        "request_timeout": timeout, "p2_timeout": timeout, "p2_star_timeout": max(timeout, ids.p2_star),
        "use_server_timing": False,   # a loaded bench answers later than a P2 of 50 ms now and then
    })
    return config


@contextlib.contextmanager
def open_tester(bus, ids: Identifiers | None = None, timeout: float = 2.0):
    """A udsoncan ``Client`` to the TCU on ``bus`` (a python-can bus this tester alone reads), open while in use."""
    ids = ids or identifiers()
    stack = isotp.CanStack(bus, address=isotp.Address(isotp.AddressingMode.Normal_11bits, txid=ids.request,
                                                      rxid=ids.response), params=TESTER_ISOTP_PARAMS)
    with Client(PythonIsoTpConnection(stack), config=client_config(ids, timeout)) as client:
        yield client


@contextlib.contextmanager
def tester_errors():
    """udsoncan's failures as shiftbench errors: one line each."""
    try:
        yield
    except NegativeResponseException as exc:
        r = exc.response
        raise UsageError(f"negative response to {r.service.get_name()}: {r.code_name} (NRC 0x{r.code:02X})") from None
    except TimeoutException as exc:
        raise BusError(f"no response from the TCU ({exc})") from None
    except UnexpectedResponseException as exc:
        raise BusError(f"unexpected response from the TCU ({exc})") from None
