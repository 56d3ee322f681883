"""Bundled hand rig data (built by ``python -m hoconv_plugins.rigs.build``)."""
