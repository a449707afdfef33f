"""The studio: a web page to explore and refine faces by hand, served by ``onmodel studio`` (docs/studio.md).

The page drives the daemon as one more source (``studio``) and shows its corrected stream; the refinement map comes
from the refinement service. The server speaks to both through the core's wire protocol and request/reply client.
The page's static files are in ``static/``: the studio's modules, the face module and the vendored three.js.
"""

#: The port ``onmodel studio`` serves on unless told otherwise.
DEFAULT_PORT = 8770
