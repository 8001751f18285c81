"""meshcat without a server: record a visualizer's commands and replay them in one page.

meshcat 0.3.2's own ``Visualizer.static_html()`` asks a zmq/websocket server subprocess for
the scene. Here the visualizer is given a :class:`RecordingWindow` that keeps its commands in
process instead, so no server, port or subprocess is involved, and :func:`page_html` packs
them into one HTML page the way that server does: meshcat's viewer bundle (three.js
included) inline in a ``<script>``, then the commands as base64 msgpack blobs, decoded
synchronously in order. The page loads nothing from a network or a server and opens from a
``file://`` path.
"""

from __future__ import annotations

import base64
import html
import warnings
from pathlib import Path
from types import ModuleType

from coop.exceptions import VisualizationError


class RecordingWindow:
    """A meshcat ``ViewerWindow`` stand-in that keeps the commands instead of sending them.

    ``meshcat.Visualizer(window=...)`` talks to its window through ``send(command)`` and
    ``get_scene()`` only (``static_html()`` calls the latter).

    Attributes:
        commands: Each command sent, msgpack-packed (floats in single precision), in order.
        title: The page's title.
        caption: HTML shown over the scene (already escaped).
        web_url: Empty: there is no server (meshcat reads it).
    """

    def __init__(self, title: str = "MeshCat", caption: str = "") -> None:
        self.commands: list[bytes] = []
        self.title = title
        self.caption = caption
        self.web_url = ""

    def send(self, command: object) -> None:
        """Keep a meshcat command, packed as the server would send it."""
        import umsgpack

        self.commands.append(
            umsgpack.packb(command.lower(), force_float_precision="single")  # type: ignore[attr-defined]
        )

    def get_scene(self) -> str:
        """The page replaying every command kept so far."""
        return page_html(self.commands, self.title, self.caption)


def import_meshcat() -> ModuleType:
    """``import meshcat`` (its server module warns of a pyzmq deprecation on import)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import meshcat
        import meshcat.animation
        import meshcat.geometry
    return meshcat


def viewer_bundle() -> str:
    """The text of meshcat's viewer bundle (``main.min.js``, three.js included).

    Raises:
        VisualizationError: The installed meshcat has no bundle.
    """
    # Where meshcat's server reads it from (meshcat.servers.zmqserver.VIEWER_ROOT).
    path = Path(import_meshcat().__file__).parent / "viewer" / "dist" / "main.min.js"
    try:
        return path.read_text(encoding="utf-8")
    except OSError as error:
        raise VisualizationError(f"meshcat's viewer bundle {str(path)!r} is missing") from error


def page_html(commands: list[bytes], title: str, caption: str) -> str:
    """The page that replays ``commands`` in meshcat's viewer, with a caption and a clock.

    Args:
        commands: Packed meshcat commands, in order (:attr:`RecordingWindow.commands`).
        title: The page's title (escaped here).
        caption: HTML shown over the scene (already escaped).

    Returns:
        The whole page, the viewer bundle inline.

    Raises:
        VisualizationError: The installed meshcat has no bundle.
    """
    blobs = ",\n".join(f'"{base64.b64encode(c).decode("ascii")}"' for c in commands)
    return f"""<!DOCTYPE html>
<html>
<head>
<meta charset="utf-8">
<title>{html.escape(title)}</title>
<style>
body {{ margin: 0; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#caption {{ position: absolute; top: 8px; left: 8px; padding: 6px 10px; font: 13px sans-serif;
  background: rgba(255, 255, 255, 0.85); border-radius: 4px; pointer-events: none; }}
#caption .swatch {{ display: inline-block; width: 12px; height: 12px; margin-right: 4px;
  vertical-align: middle; }}
</style>
</head>
<body>
<div id="meshcat-pane"></div>
<div id="caption">{caption}<div id="clock"></div></div>
<script>
{viewer_bundle()}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
(function () {{
  function bytes(text) {{
    var raw = atob(text), out = new Uint8Array(raw.length);
    for (var i = 0; i < raw.length; i++) {{ out[i] = raw.charCodeAt(i); }}
    return out;
  }}
  var commands = [
{blobs}
  ];
  for (var i = 0; i < commands.length; i++) {{
    viewer.handle_command_bytearray(bytes(commands[i]));
  }}
  var clock = document.getElementById("clock");
  setInterval(function () {{
    if (viewer.animator) {{ clock.textContent = "t = " + viewer.animator.time.toFixed(2) + " s"; }}
  }}, 100);
}})();
</script>
</body>
</html>
"""
