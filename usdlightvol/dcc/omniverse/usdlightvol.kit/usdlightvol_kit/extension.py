"""Omniverse Kit extension: a "Light Volumes > Bake light volumes" menu item.

The command bakes omni.usd's current stage in memory through usdlightvol.dcc.commands
(results on the stage's edit target, data files beside it or in <tmp>/usdlightvol/<name>).
"""

import omni.ext
import omni.usd
from omni.kit.menu.utils import MenuItemDescription, add_menu_items, remove_menu_items

from usdlightvol.dcc.kit_command import bake_current_stage

MENU = "Light Volumes"


class LightVolumeExtension(omni.ext.IExt):
    def on_startup(self, ext_id):
        self._items = [MenuItemDescription(name="Bake light volumes", onclick_fn=self._bake)]
        add_menu_items(self._items, MENU)

    def on_shutdown(self):
        remove_menu_items(self._items, MENU)

    def _bake(self):
        bake_current_stage(omni.usd.get_context().get_stage(), log=print)
