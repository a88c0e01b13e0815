"""A scene as one self-contained HTML file: Meshcat's three.js viewer (the ``main.min.js`` that ships inside
the meshcat package) inlined with the scene's commands, plus a play/pause button and a time slider.

No server is involved and the page loads nothing from the network. ``window.poppyViewer`` exposes
``viewer`` (the Meshcat viewer), ``duration`` [s], ``seek(t)``, ``play()``, ``pause()``, ``time()`` and
``status()`` (the scene's status text at the current time, e.g. whether the simulated robot has fallen).
"""

from __future__ import annotations

import base64
import html as html_lib
import json
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import meshcat

from poppy_ctrl.io import atomic_write, check_output_path
from poppy_ctrl.viewer.commands import pack, scene_commands

if TYPE_CHECKING:  # annotations only: the scene module is above this one (Scene.to_html imports html)
    from poppy_ctrl.viewer.scene import Scene

MESHCAT_JS = Path(meshcat.__file__).resolve().parent / "viewer" / "dist" / "main.min.js"

_TEMPLATE = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>__TITLE__</title>
<style>
body { margin: 0; overflow: hidden; font: 13px sans-serif; }
#meshcat-pane { width: 100vw; height: 100vh; overflow: hidden; }
#poppy-controls { position: absolute; left: 8px; bottom: 8px; right: 300px; display: flex; gap: 8px;
  align-items: center; background: rgba(255,255,255,0.8); padding: 4px 8px; border-radius: 4px; }
#poppy-slider { flex: 1; }
#poppy-title { position: absolute; left: 8px; top: 8px; background: rgba(255,255,255,0.8); padding: 2px 6px; }
#poppy-status { position: absolute; left: 8px; top: 32px; background: rgba(255,255,255,0.8); padding: 2px 6px; }
#poppy-status.fallen { color: #c00; font-weight: bold; }
</style></head>
<body>
<div id="meshcat-pane"></div>
<div id="poppy-title">__TITLE__</div>
<div id="poppy-status"></div>
<div id="poppy-controls">
  <button id="poppy-play" type="button">pause</button>
  <input id="poppy-slider" type="range" min="0" max="__DURATION__" step="0.001" value="0">
  <span id="poppy-time">0.000 s</span>
</div>
<script>__MESHCAT_JS__</script>
<script>
(function () {
  var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
  var commands = __COMMANDS__;
  for (var i = 0; i < commands.length; i++) {
    var raw = atob(commands[i]);
    var bytes = new Uint8Array(raw.length);
    for (var k = 0; k < raw.length; k++) bytes[k] = raw.charCodeAt(k);
    viewer.handle_command_bytearray(bytes);
  }
  var anim = viewer.animator, duration = __DURATION__;
  var button = document.getElementById("poppy-play"), slider = document.getElementById("poppy-slider");
  var label = document.getElementById("poppy-time"), statusBox = document.getElementById("poppy-status");
  var statuses = __STATUS__;  // [time [s], text, alarm]: the text of the latest time <= now is shown
  if (!statuses.length) statusBox.style.display = "none";
  function statusAt(t) {
    var s = null;
    for (var i = 0; i < statuses.length; i++) if (statuses[i][0] <= t + 1e-9) s = statuses[i];
    return s;
  }
  function show(t) {
    slider.value = t; label.textContent = t.toFixed(3) + " s";
    var s = statusAt(t);
    statusBox.textContent = s ? s[1] : "";
    statusBox.className = s && s[2] ? "fallen" : "";
  }
  var api = {
    viewer: viewer, duration: duration,
    time: function () { return anim.actions.length ? anim.actions[0].time : 0; },
    status: function () { var s = statusAt(api.time()); return s ? s[1] : ""; },
    play: function () { anim.play(); button.textContent = "pause"; },
    pause: function () { anim.pause(); button.textContent = "play"; },
    seek: function (t) { api.pause(); anim.seek(t); show(t); viewer.render(); }
  };
  button.onclick = function () { if (anim.playing) api.pause(); else api.play(); };
  slider.oninput = function () { api.seek(parseFloat(slider.value)); };
  (function tick() { if (anim.playing) show(api.time()); requestAnimationFrame(tick); })();
  if (!anim.actions.length) { button.disabled = true; slider.disabled = true; }
  show(0);
  window.poppyViewer = api;
})();
</script>
</body>
</html>
"""


@lru_cache(maxsize=1)
def _meshcat_js() -> str:
    js = MESHCAT_JS.read_text(encoding="utf-8")
    return js.replace("</script", "<\\/script")  # cannot end the inline script early


def scene_html(scene: Scene, speed: float = 1.0) -> str:
    """The self-contained HTML page of ``scene`` (animation at ``speed`` x real time, looping)."""
    cmds = [base64.b64encode(pack(c)).decode("ascii") for c in scene_commands(scene, speed)]
    duration = float(scene.times[-1] / speed) if len(scene.times) else 0.0
    status = [[t / speed, text, bool(alarm)] for t, text, alarm in scene.status]
    page = _TEMPLATE.replace("__COMMANDS__", json.dumps(cmds)).replace("__DURATION__", f"{duration:.6f}")
    page = page.replace("__STATUS__", json.dumps(status).replace("</", "<\\/"))
    page = page.replace("__TITLE__", html_lib.escape(scene.title))
    return page.replace("__MESHCAT_JS__", _meshcat_js())  # last: the library's text is not searched


def export_html(scene: Scene, path: str | Path, speed: float = 1.0) -> int:
    """Write the scene's HTML to ``path`` atomically; returns its size [bytes]."""
    path = check_output_path(path, "--html")
    page = scene_html(scene, speed)
    data = page.encode("utf-8")
    with atomic_write(path, "wb") as f:
        f.write(data)
    return len(data)


def iframe(page: str, height: int = 480) -> str:
    """``page`` inside an ``<iframe srcdoc>`` (for Jupyter: inline, no server)."""
    return (
        f'<iframe srcdoc="{html_lib.escape(page, quote=True)}" style="width: 100%; height: {height}px; '
        'border: 1px solid #ccc;" sandbox="allow-scripts"></iframe>'
    )
