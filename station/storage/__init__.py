"""Storage of the station's records (docs/contracts.md section 7).

``Store(url)`` migrates the schema to the newest revision on open.
"""

from station.storage.store import INTERRUPTED_ERROR, TERMINAL_STATES, StorageError, Store, json_safe

__all__ = ["INTERRUPTED_ERROR", "TERMINAL_STATES", "StorageError", "Store", "json_safe"]
