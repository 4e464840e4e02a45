-- 0002: what a succeeded job analysed (drones, duration), so listings can show it without
-- reading the report.
ALTER TABLE jobs ADD COLUMN drones INTEGER;
ALTER TABLE jobs ADD COLUMN duration_s REAL;
