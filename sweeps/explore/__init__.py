"""`reachset explore`: an interactive explorer in the browser (docs/explore.md).

`compute` turns a joint into what the page draws, with the library's functions at fixed array
sizes (one compile); `app` is the starlette application serving the page (static/) and the
JSON API. The command is `sweeps.cli.explore`.
"""
