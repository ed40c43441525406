"""`ohsn up`: plan the links between hosts and start, supervise and stop a profile's services
(library code: it starts services as processes and never imports them)."""
