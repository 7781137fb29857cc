//! Serial wire format (see wire-format section of PROTOCOL.md).
