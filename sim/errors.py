"""Domain errors: every failure a user can cause is one of these, with a one-line message.

The CLI turns them into `error: <message>` on stderr and exit code 1, never a traceback.
"""


class SpicedError(Exception):
    """Base class of every error a user can cause (bad input, missing files, bad settings)."""


class ScenarioError(SpicedError):
    """A scenario violates the data model (shapes, dtypes, non-finite values, bad indices)."""


class StoreError(SpicedError):
    """A scenario store is missing, malformed, corrupted, or asked for something it lacks."""


class SourceError(SpicedError):
    """An input data file (TFRecord, WOMD protobuf, JSON) is unreadable, corrupted or malformed."""
