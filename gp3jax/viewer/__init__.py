"""`gp3 view`: a plan, an episode and ψ's answers in 3-D.

scene.py (the scene description, numpy only) and sources.py (from a scenario or an episode file) need no viewer
library; server.py serves the description with viser (the `viewer` extra, imported only there); record.py writes
it as one self-contained HTML file; browser.py takes pictures of either in headless Chromium.
"""
