"""Output folders: crash-safe writing (:mod:`.folder`), the controller export (:mod:`.export`) and
the writer of a run's files (:mod:`.write`, imported on use: it pulls in the report layer)."""
from .export import SCHEDULE_RULE, controller_arrays
from .folder import (COMMITTED, FAULT_HOOK, FAULT_STAGES, MANIFEST, OutputFolderError, atomic_folder, check_target,
                     defer_signal, foreign_entries, lock_path, output_lock, read_manifest, recover_and_clean, swap_in,
                     write_manifest)

__all__ = ["COMMITTED", "FAULT_HOOK", "FAULT_STAGES", "MANIFEST", "OutputFolderError", "SCHEDULE_RULE", "atomic_folder",
           "check_target", "controller_arrays", "defer_signal", "foreign_entries", "lock_path", "output_lock",
           "read_manifest", "recover_and_clean", "swap_in", "write_manifest"]
