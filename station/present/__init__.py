"""Presentation: what the station draws and serves, above the use cases it shows.

The live view's model and its overlay (:mod:`liveview`, :mod:`overlay`), what the lens is worth
over the image (:mod:`lensmap`), the report page (:mod:`report`), the printable target sheets
(:mod:`sheets`), and the web server of the live view and the run log (:mod:`web`,
:mod:`logview`, with the page's files in ``static/``). The use cases in :mod:`station.app`
know none of it: a running measurement talks to a :class:`station.app.view.View`.
"""
