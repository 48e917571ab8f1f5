"""usdview plug-in: a "Light volumes" menu with the "Bake light volumes" command.

usdview finds it through PXR_PLUGINPATH_NAME=<this folder> (plugInfo.json names this module);
the command itself is usdlightvol.dcc.usdview_command.bake_command.
"""

from pxr import Tf
from pxr.Usdviewq.plugin import PluginContainer

from ..usdview_command import bake_command


class LightVolumePluginContainer(PluginContainer):
    """Registers the bake command and puts it in a "Light volumes" menu."""

    def registerPlugins(self, plugRegistry, usdviewApi):
        self._bake = plugRegistry.registerCommandPlugin(
            "LightVolumePluginContainer.bake", "Bake light volumes", bake_command
        )

    def configureView(self, plugRegistry, plugUIBuilder):
        plugUIBuilder.findOrCreateMenu("Light volumes").addItem(self._bake)


Tf.Type.Define(LightVolumePluginContainer)
