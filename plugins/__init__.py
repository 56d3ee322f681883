"""hoconv's built-in plugins (importable as ``hoconv_plugins``), registered exactly like
third-party plugins through the ``hoconv`` entry-point group."""
