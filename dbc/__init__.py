"""The bus contract: dbc/vawt.dbc and everything every node and log reader shares about it.

Layer 0 (docs/architecture.md): it imports no other package of the project. Modules:
:mod:`dbc.errors` (SpecError, the one-line error of bad input anywhere); :mod:`dbc.database`
(the cantools model of vawt.dbc: frame ids, signal ranges, VAL_ enums, policy ids, theta sizes);
:mod:`dbc.frames` (the one frame-validation rule); :mod:`dbc.codec` (E2E encoder and decoder);
:mod:`dbc.paramblock` and :mod:`dbc.auth` (the parameter block and its authentication);
:mod:`dbc.ticks` (the 16-bit tick counters unwrapped); :mod:`dbc.bus` (which CAN bus);
:mod:`dbc.node` (the base class of every node); :mod:`dbc.protocol` (the node processes'
pipe words, the safe-law and lockstep constants); :mod:`dbc.mcap_format` and
:mod:`dbc.mcap_reader` (the MCAP log format and its reader). Importing it loads none of them."""
