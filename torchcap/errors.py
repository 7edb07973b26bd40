"""User-facing errors: raised for bad input, printed without a traceback by the CLI."""


class TorchcapError(Exception):
    """A problem with the user's input (files, options, values), with a message naming it."""
