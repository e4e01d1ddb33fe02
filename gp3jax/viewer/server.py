"""The live viewer: a `ViewerScene` served by viser to a browser.

    app = ViewerApp(viewer_scene, host="127.0.0.1", port=8080)   # serves at once; app.url, app.port
    app.wait()                                                  # until Ctrl-C

The scene: the shelf boards, the camera frustum of every viewpoint, and per move (a slider steps through them) the
cloud the planner saw coloured by object, the objects still on the shelf as translucent prisms (mesh objects as
their hulls), the object taken out, its approach corridor from the chosen viewpoint (highlighted) and the target's
marker. Picking an object (in the list, or by clicking its prism) shows its ψ row and φ at that move.

viser is imported here only, when a viewer is made: gp3jax imports without it. A port in use is passed over for
the next free one (`ViewerApp.port` is the one bound).
"""

from __future__ import annotations

import threading
import time

import numpy as np

from gp3jax.viewer.scene import (SHELF_COLOUR, ViewerScene, degrees, describe_move, format_psi_row, object_mesh,
                                 point_colours, prism, shelf_boxes)

MISSING = "gp3 view needs viser, the viewer extra: pip install -e '.[viewer]'"
CORRIDOR_COLOUR = (255, 140, 0)
CHOSEN_VIEW_COLOUR = (255, 140, 0)
CAMERA_COLOUR = (70, 70, 70)


def require_viser():
    """The viser module, or ImportError saying how to install it."""
    try:
        import viser  # the optional `viewer` extra
    except ImportError as e:
        raise ImportError(MISSING) from e
    return viser


def _option(vs: ViewerScene, j: int) -> str:
    o = vs.scene.objects[j]
    return f"{j}: {o.kind}" + (" (target)" if j == vs.scene.target else "")


class ViewerApp:
    """A viser server showing one ViewerScene. host / port: where to listen (a port in use: the next free one);
    `port` is the port bound, `url` the page's address. ValueError for a port outside 0..65535."""

    def __init__(self, vs: ViewerScene, host: str = "127.0.0.1", port: int = 8080, verbose: bool = False) -> None:
        if not 0 <= int(port) <= 65535:
            raise ValueError(f"port must be in 0..65535, got {port}")
        viser = require_viser()
        if not vs.frames:
            raise ValueError("nothing to show: the episode has no moves")
        self.vs = vs
        self.host = host
        self.requested_port = int(port)
        self.server = viser.ViserServer(host=host, port=int(port), verbose=verbose)
        self.port = int(self.server.get_port())
        self._lock = threading.Lock()
        self._frame = 0
        self._build_static()
        self._groups = [self._build_frame(i) for i in range(len(vs.frames))]
        self._build_gui()
        self.show(0)

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"http://{host}:{self.port}/"

    # -- scene --------------------------------------------------------------------------------------------------

    def _build_static(self) -> None:
        vs, scene = self.vs, self.server.scene
        scene.set_up_direction("+z")
        shelf = vs.scene.shelf
        cam = self.server.initial_camera
        cam.position = (0.0, -0.62, 0.62)
        cam.look_at = (0.0, shelf.depth * 0.55, 0.02)
        cam.up = (0.0, 0.0, 1.0)
        for name, centre, size in shelf_boxes(shelf):
            scene.add_box(f"/shelf/{name}", color=tuple(int(c) for c in SHELF_COLOUR), dimensions=tuple(size),
                          position=tuple(centre), wireframe=name == "top")
        for k, c in enumerate(vs.cameras):
            scene.add_camera_frustum(f"/cameras/{k}", fov=c.fov, aspect=c.aspect, scale=0.045, color=CAMERA_COLOUR,
                                     wxyz=tuple(c.wxyz), position=tuple(c.position), thickness=0.002)
            scene.add_label(f"/cameras/{k}/label", degrees(c.angle), position=(0.0, -0.02, 0.0))

    def _build_frame(self, i: int):
        vs, scene = self.vs, self.server.scene
        f = vs.frames[i]
        colours = vs.colours
        root = f"/move_{i}"
        group = scene.add_frame(root, show_axes=False, visible=False)
        scene.add_point_cloud(f"{root}/cloud", points=f.cloud_xyz, colors=point_colours(f.cloud_obj, colours),
                              point_size=0.005, point_shape="rounded")
        sides = vs.scene.sides
        for j, o in enumerate(f.objects):
            if not f.present[j]:
                continue
            verts, faces = object_mesh(o, sides)
            moved = j == f.obj
            mesh = scene.add_mesh_simple(f"{root}/objects/{j}", verts, faces, color=tuple(int(c) for c in colours[j]),
                                         opacity=0.85 if moved else 0.3, flat_shading=True)
            mesh.on_click(lambda _event, j=j: self.select(j))
        t = vs.scene.target
        o = f.objects[t]
        scene.add_icosphere(f"{root}/target", radius=0.012, color=(214, 39, 40),
                            position=(o.x, o.y, o.height + 0.03))
        scene.add_label(f"{root}/target/label", "target", position=(0.0, 0.0, 0.02))
        verts, faces = prism(f.corridor, *f.corridor_z)
        scene.add_mesh_simple(f"{root}/corridor", verts, faces, color=CORRIDOR_COLOUR, opacity=0.4, side="double")
        c = vs.cameras[f.view]
        scene.add_camera_frustum(f"{root}/viewpoint", fov=c.fov, aspect=c.aspect, scale=0.055,
                                 color=CHOSEN_VIEW_COLOUR, wxyz=tuple(c.wxyz), position=tuple(c.position),
                                 thickness=0.004)
        m = f.objects[f.obj]
        verb = "grasp" if f.obj == t else "take out"
        scene.add_label(f"{root}/move_label", f"move {i + 1}: {verb} {f.obj} from {degrees(vs.angles[f.view])}",
                        position=(m.x, m.y, m.height + 0.06))
        return group

    # -- GUI ----------------------------------------------------------------------------------------------------

    def _build_gui(self) -> None:
        vs, gui = self.vs, self.server.gui
        outcome = ", ".join(f"{k} {v}" for k, v in vs.outcome.items() if v is not None)
        gui.add_markdown(f"**{vs.title}**" + (f"  \n{outcome}" if outcome else ""))
        n = len(vs.frames)
        self._slider = gui.add_slider("move", min=1, max=max(n, 2), step=1, initial_value=1, disabled=n < 2)
        self._slider.on_update(lambda _e: self.show(int(self._slider.value) - 1))
        self._move_text = gui.add_markdown("")
        self._options = [_option(vs, j) for j in range(vs.scene.num_objects)]
        self._dropdown = gui.add_dropdown("object", self._options,
                                          initial_value=self._options[vs.scene.target])
        self._dropdown.on_update(lambda _e: self._show_row())
        self._row_text = gui.add_markdown("")

    def select(self, j: int) -> None:
        """Show object j's ψ row and φ at the current move."""
        self._dropdown.value = self._options[j]
        self._show_row()

    def show(self, i: int) -> None:
        """Show move i (0-based)."""
        i = int(np.clip(i, 0, len(self.vs.frames) - 1))
        with self._lock:
            self._frame = i
            for k, g in enumerate(self._groups):
                g.visible = k == i
            self._move_text.content = describe_move(self.vs, i)
        self._show_row()

    def _show_row(self) -> None:
        j = self._options.index(self._dropdown.value)
        f = self.vs.frames[self._frame]
        if f.readout is None:
            self._row_text.content = "No ψ/φ readout at this move."
            return
        self._row_text.content = format_psi_row(self.vs.psi_row(self._frame, j), self.vs.angles)

    # -- lifetime -----------------------------------------------------------------------------------------------

    def clients(self) -> int:
        """How many browsers are connected now."""
        return len(self.server.get_clients())

    def wait(self) -> None:
        """Serve until interrupted (Ctrl-C), then stop."""
        try:
            while True:
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    def stop(self) -> None:
        self.server.stop()
