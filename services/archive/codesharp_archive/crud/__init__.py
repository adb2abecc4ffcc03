"""Reads and writes of the archive: the layer between the routes and the ORM, one module per
resource (:mod:`.skills`, :mod:`.records`, :mod:`.runs`, :mod:`.fm_calls`) over what they
share (:mod:`.common`).

Every write runs inside the caller's single transaction, starts by bumping the archive
revision (which also serialises writers on both databases) and raises an
:class:`~codesharp_archive.crud.common.ArchiveError` with a message that says how to fix the
request, so a bad write leaves nothing behind. Writes are idempotent: a resent skill or
version with the same content hash, or a record with the same client key, returns what the
first request made.
"""
