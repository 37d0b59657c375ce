"""Applications on top of the library: the ``lmcontrol`` command line and the paper runner."""
