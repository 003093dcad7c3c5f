"""`client export` and `client import`: a stored dataset to files and back (docs/exchange.md).

`transfer.py` moves episodes between the server and an `Exported` (fetch, check, upload);
`minari_format.py` ([minari] extra) and `pandr_format.py` turn an `Exported` into files and
back. Only the command modules import these, when the command runs.
"""
