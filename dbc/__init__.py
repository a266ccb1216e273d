"""The bus contract: dbc/vawt.dbc and everything every node and log reader shares about it.

Layer 0 of the project (docs/architecture.md): it imports no other package of the project, and
every other package may import it.

- :mod:`dbc.errors`: :class:`~dbc.errors.SpecError`, the one-line error of bad input anywhere;
- :mod:`dbc.database`: the cantools model of vawt.dbc, frame ids, signal ranges, the enums of its
  VAL_ tables, the policy ids and theta sizes of the bus;
- :mod:`dbc.frames`: the one frame-validation rule (length, decode, range) of nodes and recorder;
- :mod:`dbc.codec`: encoder and decoder with the E2E protection (CRC-8, alive counter);
- :mod:`dbc.paramblock`: the parameter block (ParamHeader + ParamData, CRC-32, bounds);
- :mod:`dbc.auth`: its authentication (HMAC-SHA256 tag, key file, freshness that only increases);
- :mod:`dbc.ticks`: the 16-bit tick counters of the measurement frames, unwrapped;
- :mod:`dbc.bus`: which CAN bus a run uses (python-can's order, plus ours);
- :mod:`dbc.node`: the base class of every node on the bus;
- :mod:`dbc.protocol`: the node processes' pipe words, the safe-law and lockstep constants;
- :mod:`dbc.mcap_format` and :mod:`dbc.mcap_reader`: the MCAP log format and its reader.
"""
