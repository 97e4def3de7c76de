-- ATI store: runs, lookup tables, bandit statistics and the decision log.
CREATE TABLE runs (
    id            INTEGER PRIMARY KEY AUTOINCREMENT,
    kind          TEXT    NOT NULL,              -- serve, bench-laps, ...
    started_at    TEXT    NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    finished_at   TEXT,
    seed          INTEGER,
    config        TEXT    NOT NULL DEFAULT '{}', -- JSON
    status        TEXT    NOT NULL DEFAULT 'running'
);

-- The consolidated policy: one row per modality × context.
CREATE TABLE lookup_tables (
    modality         TEXT    NOT NULL,
    context          INTEGER NOT NULL CHECK (context >= 0),
    arm              INTEGER NOT NULL CHECK (arm >= 0),
    offsets          TEXT    NOT NULL,            -- JSON array, grid steps per L2 knob
    value            REAL    NOT NULL,
    visits           INTEGER NOT NULL CHECK (visits >= 0),
    consolidated_at  INTEGER NOT NULL,            -- ns on the run's injected clock
    updated_at       TEXT    NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    PRIMARY KEY (modality, context)
);

-- Shape of each modality's table, so a table is never read back into the wrong bandit.
CREATE TABLE policies (
    modality   TEXT    PRIMARY KEY,
    device     TEXT    NOT NULL,
    contexts   INTEGER NOT NULL,
    arms       INTEGER NOT NULL,
    mode       TEXT    NOT NULL DEFAULT 'learn'
);

CREATE TABLE bandit_stats (
    modality      TEXT    NOT NULL,
    context       INTEGER NOT NULL,
    arm           INTEGER NOT NULL,
    pulls         INTEGER NOT NULL,
    reward_sum    REAL    NOT NULL,
    reward_sq_sum REAL    NOT NULL,
    PRIMARY KEY (modality, context, arm)
);

-- Every L2 decision, with the propensity of the policy that made it (for off-policy evaluation).
CREATE TABLE decisions (
    id          INTEGER PRIMARY KEY,
    run_id      INTEGER NOT NULL REFERENCES runs(id),
    t_ns        INTEGER NOT NULL,
    modality    TEXT    NOT NULL,
    context     INTEGER NOT NULL,
    arm         INTEGER NOT NULL,
    propensity  REAL    NOT NULL CHECK (propensity > 0 AND propensity <= 1),
    reward      REAL,
    setting     TEXT    NOT NULL,                 -- JSON array of grid indices
    clamped     INTEGER NOT NULL DEFAULT 0        -- 1 when L1 moved any knob
);
CREATE INDEX decisions_by_run ON decisions (run_id, modality, t_ns);
