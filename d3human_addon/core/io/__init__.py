"""core.io: the sequence folder (read, validate, import) and atomic file writing.

sequence.load_sequence / sequence.validate read and check a sequence folder;
importers.* bring outside data into one (docs/sequence_folder.md). Submodules are
imported explicitly, so `core.io.atomic` stays free of OpenCV.
"""
