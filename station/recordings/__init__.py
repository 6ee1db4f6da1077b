"""Recordings: read (CSV, imu_tk pair, session recording), validate, write.

```python
from station.recordings import load_recording, Recording, RecordingWriter
rec = load_recording("REC.csv")            # or ("acc.mat", "gyro.mat"), or "s-1.imurec"
w = RecordingWriter("s-1.imurec", {"device": "sim:"}); w.append(t, accel, gyro); w.close()
```
"""

from station.recordings.csvfile import CsvWriter, read_csv, write_csv
from station.recordings.errors import (
    ColumnError,
    CorruptRecording,
    FileUnreadable,
    InvalidRows,
    IrregularTime,
    LongGap,
    MismatchedPair,
    NonMonotonicTime,
    NonNumericCell,
    RecordingError,
    TimeUnitError,
    TooShort,
    UnknownFormat,
)
from station.recordings.imurec import EXTENSION, RecordingWriter, read_imurec
from station.recordings.imutk import write_imutk_pair
from station.recordings.loader import load_recording
from station.recordings.model import Recording
from station.recordings.validation import ValidationPolicy, preprocess

__all__ = [
    "EXTENSION",
    "ColumnError",
    "CorruptRecording",
    "CsvWriter",
    "FileUnreadable",
    "InvalidRows",
    "IrregularTime",
    "LongGap",
    "MismatchedPair",
    "NonMonotonicTime",
    "NonNumericCell",
    "Recording",
    "RecordingError",
    "RecordingWriter",
    "TimeUnitError",
    "TooShort",
    "UnknownFormat",
    "ValidationPolicy",
    "load_recording",
    "preprocess",
    "read_csv",
    "read_imurec",
    "write_csv",
    "write_imutk_pair",
]
