"""Studies built on the public pieces: the resumable sweep engine, the paper study and the
stability-margin study, each split into computation and report. Imports everything below
it, never the CLI."""
