"""easyrig's application layer: the command line, the Qt window, worker threads, settings."""
