"""What steptrack writes, and how: whole-or-nothing files, locks, the output rule, records.

:mod:`.atomic` (temp file then rename, O_EXCL|O_NOFOLLOW locks, writers in a fresh
process), :mod:`.outputs` (the output rule: what a command may create, resume or replace),
:mod:`.records` (the names of every run record). A leaf wing: it imports only the root.
"""
