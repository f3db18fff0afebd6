"""Run-time classes: the registry every detector derives from, the in-memory store, the bank file format, and the
shots', negatives' and calibration's rules (``airdet.live`` keeps a detector's classes persisted while it runs)."""
from .bank_file import ClassBankError, check_bank_path, read_bank, read_header, save_bank
from .entries import BankEntry, CalibrationState, DetectionSet, Negatives, StoreState, SupportCrops
from .registry import ClassRegistry
from .store import ClassStore

__all__ = ["ClassRegistry", "ClassStore", "ClassBankError", "BankEntry", "CalibrationState", "DetectionSet",
           "Negatives", "StoreState", "SupportCrops", "check_bank_path", "read_bank", "read_header", "save_bank"]
