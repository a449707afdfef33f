"""The browser studio: the page's static files (``static/``: the face module, the vendored three.js)."""
