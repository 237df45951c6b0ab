"""The ``laptraj`` command line (installed as the package ``laptraj_cli``)."""
