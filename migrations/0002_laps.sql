-- Lap benchmark records: every lap of a run with its settings, QV, L3/L4 outputs and decisions.
CREATE TABLE laps (
    id                 INTEGER PRIMARY KEY,
    run_id             INTEGER NOT NULL REFERENCES runs(id),
    phase              TEXT    NOT NULL,      -- train | eval | alternating
    sensing            TEXT    NOT NULL,      -- AE | EIS | L1 | L1/L2
    scene              TEXT    NOT NULL,
    lap                INTEGER NOT NULL,
    light              TEXT    NOT NULL,      -- bright | dark
    best_frame         INTEGER,
    l3_label           TEXT,
    l3_conf            REAL,
    best_laplacian_var REAL,
    l4_best_label      TEXT,
    l4_best_conf       REAL,
    l4_sharpest_label  TEXT,
    l4_sharpest_conf   REAL,
    l2_context         INTEGER,
    l2_arm             INTEGER,
    l2_propensity      REAL,
    l2_reward          REAL,
    mean_exposure_s    REAL    NOT NULL,
    mean_iso           REAL    NOT NULL,
    outcomes           TEXT    NOT NULL       -- JSON: per inference path, prediction/correct/L4 call/time
);
CREATE INDEX laps_by_run ON laps (run_id, phase, sensing, scene, lap);

CREATE TABLE lap_frames (
    lap_id      INTEGER NOT NULL REFERENCES laps(id),
    frame       INTEGER NOT NULL,
    t_s         REAL    NOT NULL,
    lux         REAL    NOT NULL,
    acc         REAL    NOT NULL,
    gyro        REAL    NOT NULL,
    exposure_s  REAL    NOT NULL,
    iso         REAL    NOT NULL,
    clamped     INTEGER NOT NULL,
    visible     REAL    NOT NULL,
    qv          TEXT,                          -- JSON quality vector (frames L3 ran on)
    l3_label    TEXT,
    l3_conf     REAL,
    PRIMARY KEY (lap_id, frame)
);
