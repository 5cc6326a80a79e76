"""Browser views of a capture (`fmocap live`, `fmocap view`), served by viser (the `view` extra).

`server.py` starts the page's server (a free port, one `serving on` line); `scene.py` puts people's
meshes into its 3D scene; `quick_overlay.py` draws them over a live frame. Nothing here is imported
by the rest of the package: viser is optional.
"""
