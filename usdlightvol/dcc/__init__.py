"""DCC plug-ins: thin layers over usdlightvol.bake with the host's in-memory stage.

commands.py holds the host-independent command functions every plug-in calls (tested without
any host); usdview/, houdini.py, maya.py and omniverse/ hold the host glue.
"""
