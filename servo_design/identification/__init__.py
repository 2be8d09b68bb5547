"""Identification: fit the plant's physical parameters to measured data (docs/identification.md).

Layers, each reading only the one below: :mod:`.data` (experiments read from
signal CSVs), :mod:`.model` (which config keys are fitted, their transforms,
and the refusal of keys that do not act), :mod:`.fit` (output-error least
squares on the compiled simulator, intervals), :mod:`.frf` (H1 and indirect
frequency-response estimates), :mod:`.workflow` (orchestration and outputs).
"""
