"""``kilnd historian``: every sample on the bus into PostgreSQL, and history by zenoh query.

- :mod:`kilnd.apps.historian.intake`    the subscriber's callback (queue only) and the batcher
- :mod:`kilnd.apps.historian.spool`     batches, the bounded spool on disk, the ordered backlog
- :mod:`kilnd.apps.historian.writer`    batches into the database by COPY, exactly once; partitions, retention
- :mod:`kilnd.apps.historian.selector`  a query's ``_time``/``_limit``/``step`` and its SQL (pure)
- :mod:`kilnd.apps.historian.query`     the queryable and its worker threads
- :mod:`kilnd.apps.historian.main`      the command line, the status, start and stop

The schema and the payload-row mapping are :mod:`kilnd.tools.pg_schema` (shared with the
``postgresql://`` recording source). Needs the ``historian`` extra (psycopg 3).
"""
