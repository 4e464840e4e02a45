-- 0003: how many times a job's attempt ended without its worker finishing it (the process died
-- or stopped answering while it ran). A job that crashed once is quarantined: it runs again only
-- alone, with no other job beside it, and while it runs nothing else is claimed; if it crashes
-- again it fails for good. So one job that kills the process cannot take other jobs down with
-- it, again and again.
ALTER TABLE jobs ADD COLUMN crashes INTEGER NOT NULL DEFAULT 0;
