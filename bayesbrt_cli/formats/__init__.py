"""Every file a stage reads or writes: its schema, units, version and identity, its
writer and its one reader (``files`` holds what they share: checksums, atomic writes,
generations, the folder lock). A format module imports no stage."""
