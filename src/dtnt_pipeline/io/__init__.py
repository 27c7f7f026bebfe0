"""File I/O: atomic writes, the names of a stage directory's files, the streaming shard writer and the record
it hashes, Arrow column helpers, one-line OS-error messages. The stage framework built on them is `runner/`."""
