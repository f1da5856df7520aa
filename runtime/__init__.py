"""The node runtime: what a running live process needs between the transport (`channel`) and the tools (`teleop`).

Recording (`recorder`, the MCAP schemas, writer and reader), the inbox of a
delivered stream (`inbox`), the handshake and control keys (`control`), the
node's clock on the relay's time (`clock`), the
fixed-period node loop (`loop`), a node's options and entry (`node`), and
the recording relay (`relay_node`).
"""

from importlib.metadata import version

VERSION = version("teleop-aflc")  # the software version a recording names, as installed from pyproject.toml
