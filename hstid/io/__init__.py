"""Everything that touches files: raw logger readers and versioned HDF5 artifacts."""
