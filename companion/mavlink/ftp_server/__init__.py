"""The pieces of the MAVLink FTP server (:mod:`companion.mavlink.ftp` puts them together):
NAK errors, path confinement to the root, sessions and uploads, replies and their cache."""
