"""The operator's window (DESIGN §12): a live web page, an HTTP API and Foxglove's live protocol
for a run, a replay or a fleet (``cpad run --live PORT``, ``cpad replay --live PORT``,
``cpad fleet --live PORT``). An optional extra, ``pip install 'cpad[live]'``; nothing here is
imported until a live view is asked for.

* :mod:`sim2d.live.state` — what the page shows (a static document and compact frames)
* :mod:`sim2d.live.hub` — where the run's thread and the server's thread meet
* :mod:`sim2d.live.api` — the FastAPI app: the page, ``/api/...``, ``/ws``
* :mod:`sim2d.live.server` — uvicorn in a thread, the token, the per-step observer of a run
* :mod:`sim2d.live.replay` — a recording played back with a time slider
* :mod:`sim2d.live.foxglove` — the same run on Foxglove's WebSocket protocol
* ``static/`` — the page: plain JavaScript modules and a canvas, no build step
"""
