"""The project's exception types.

Library code raises these with a message that tells the user what to do; only ``cli.py`` turns them
into one-line errors and exit codes (data/runtime errors exit 1, usage errors exit 2).
"""


class GeosignsError(Exception):
    """Base class: an expected failure with a user-facing, one-line message."""


class TourFormatError(GeosignsError):
    """A tour folder or one of its files does not follow docs/tour-format.md."""


class ModelFileError(GeosignsError):
    """A file is not a geosigns model, or was made for an incompatible version."""


class DatasetError(GeosignsError):
    """A training/evaluation dataset (GTSRB, GTSDB, labelled crops) is missing or malformed."""


class OutputExistsError(GeosignsError):
    """An output would be overwritten without ``--force``."""


class UsageError(GeosignsError):
    """The arguments contradict each other or the files they name (an output folder that is a tour
    folder, one tour given twice): a usage error, exit 2, that the library can only see once it looks."""
