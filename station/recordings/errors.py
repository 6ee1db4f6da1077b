"""Typed errors for recordings that cannot be used as given.

Every error is an :class:`station.errors.InputError` (so ``station`` commands
print it as one line and exit non-zero) with a one-line ``message`` saying what
is wrong, where (file, line, time) and a ``hint`` saying what to do.
"""

from __future__ import annotations

from station.errors import InputError


class RecordingError(InputError):
    """Base of every recording problem."""

    code = "bad_recording"


class FileUnreadable(RecordingError):
    """The file is missing, a folder, or cannot be opened."""

    code = "file_unreadable"


class UnknownFormat(RecordingError):
    """The content is none of the formats the station reads."""

    code = "unknown_format"


class ColumnError(RecordingError):
    """Missing, duplicated or unexpected columns, or a row with the wrong field count."""

    code = "bad_columns"


class NonNumericCell(RecordingError):
    """A cell that is not a number."""

    code = "non_numeric"


class InvalidRows(RecordingError):
    """Too many rows holding NaN or infinite values to drop them."""

    code = "invalid_rows"


class NonMonotonicTime(RecordingError):
    """Timestamps that go backwards."""

    code = "non_monotonic_time"


class IrregularTime(RecordingError):
    """Timestamps without a steady sample rate."""

    code = "irregular_time"


class TimeUnitError(RecordingError):
    """Timestamps that are evidently not in seconds."""

    code = "time_units"


class LongGap(RecordingError):
    """A gap in the timestamps too long to bridge, or too many dropped samples."""

    code = "long_gap"


class MismatchedPair(RecordingError):
    """Accelerometer and gyroscope files of an imu_tk pair that do not match."""

    code = "mismatched_pair"


class TooShort(RecordingError):
    """Too few samples to do anything with."""

    code = "too_short"


class CorruptRecording(RecordingError):
    """A session recording whose header is damaged or of an unknown version."""

    code = "corrupt_recording"
