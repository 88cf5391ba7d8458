"""The web ground station: an aiohttp server that is a MAVLink ground station, and its page.

``rover web URL`` runs it; :func:`webstation.server.serve` starts it inside another
asyncio program's loop. See ``docs/web.md``.
"""

#: The map's tiles unless ``--web-tiles`` says otherwise; here, not in :mod:`.server`, so
#: that checking the command line does not import aiohttp.
DEFAULT_TILES = "https://tile.openstreetmap.org/{z}/{x}/{y}.png"
