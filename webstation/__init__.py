"""The web ground station: an aiohttp server that is a MAVLink ground station, and its page.

``rover web URL`` runs it; :func:`webstation.server.serve` starts it inside another
asyncio program's loop. See ``docs/web.md``.
"""
