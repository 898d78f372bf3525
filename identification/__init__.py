"""Data matrices, persistency of excitation, system identification, MFD fitting, HDF5 data sets."""
