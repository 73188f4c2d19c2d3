//! All file input and output.
