"""Drive profiles: generators, limits, CSV and RPC III files, drive-file iteration."""
