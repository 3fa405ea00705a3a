"""The one error type of the message contract."""


class SchemaError(ValueError):
    """A message does not follow msgs_schema; the text is a one-line reason."""
