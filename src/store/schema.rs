//! The SQLite schema, versioned with `PRAGMA user_version`.
//!
//! Migrations run in order inside one transaction at open; a database written by a newer loopd is
//! refused rather than guessed at.

use rusqlite::Connection;

use crate::error::{Error, Result};

/// Each entry upgrades the schema from version `i` to `i + 1`.
const MIGRATIONS: &[&str] = &[
    // 1: sessions, keyframes with their images and depth, client poses, trajectory revisions with
    // optimised poses, and tables ready for descriptors, local features and loops.
    r#"
    CREATE TABLE maps (
        name        TEXT PRIMARY KEY,
        created_at  REAL NOT NULL
    );
    CREATE TABLE sessions (
        id          TEXT PRIMARY KEY,
        name        TEXT NOT NULL,
        map         TEXT NOT NULL REFERENCES maps(name),
        fx REAL NOT NULL, fy REAL NOT NULL, cx REAL NOT NULL, cy REAL NOT NULL,
        distortion  TEXT NOT NULL,          -- JSON array k1 k2 p1 p2 [k3]
        width       INTEGER NOT NULL,
        height      INTEGER NOT NULL,
        created_at  REAL NOT NULL
    );
    CREATE INDEX sessions_by_map ON sessions(map);
    -- A keyframe exactly as received. The pose columns hold the first pose sent (they take part in
    -- the content hash that detects conflicting resends); `client_poses` holds the latest.
    CREATE TABLE keyframes (
        session_id  TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
        keyframe_id INTEGER NOT NULL,
        timestamp   REAL NOT NULL,
        tx REAL NOT NULL, ty REAL NOT NULL, tz REAL NOT NULL,
        qx REAL NOT NULL, qy REAL NOT NULL, qz REAL NOT NULL, qw REAL NOT NULL,
        image_format TEXT NOT NULL,
        image       BLOB NOT NULL,
        depth_kind  TEXT NOT NULL,          -- none | sparse | image
        depth       BLOB,                   -- sparse: f32 LE triples (u, v, inverse depth); image: PNG
        depth_points INTEGER NOT NULL,
        depth_scale REAL,                   -- image: units per metre
        content_hash BLOB NOT NULL,         -- SHA-256 of timestamp, pose, image and depth
        received_at REAL NOT NULL,
        PRIMARY KEY (session_id, keyframe_id)
    ) WITHOUT ROWID;
    -- The client's latest odometry pose of each keyframe (world_from_camera).
    CREATE TABLE client_poses (
        session_id  TEXT NOT NULL,
        keyframe_id INTEGER NOT NULL,
        tx REAL NOT NULL, ty REAL NOT NULL, tz REAL NOT NULL,
        qx REAL NOT NULL, qy REAL NOT NULL, qz REAL NOT NULL, qw REAL NOT NULL,
        updated_at  REAL NOT NULL,
        PRIMARY KEY (session_id, keyframe_id),
        FOREIGN KEY (session_id, keyframe_id) REFERENCES keyframes(session_id, keyframe_id) ON DELETE CASCADE
    ) WITHOUT ROWID;
    -- One row per optimisation result; revision 0 (client poses) has no row.
    CREATE TABLE trajectory_revisions (
        session_id  TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
        revision    INTEGER NOT NULL,
        created_at  REAL NOT NULL,
        reason      TEXT NOT NULL,
        PRIMARY KEY (session_id, revision)
    ) WITHOUT ROWID;
    -- Optimised Sim(3) poses (world_from_camera with scale) of a revision.
    CREATE TABLE optimised_poses (
        session_id  TEXT NOT NULL,
        revision    INTEGER NOT NULL,
        keyframe_id INTEGER NOT NULL,
        tx REAL NOT NULL, ty REAL NOT NULL, tz REAL NOT NULL,
        qx REAL NOT NULL, qy REAL NOT NULL, qz REAL NOT NULL, qw REAL NOT NULL,
        scale       REAL NOT NULL,
        PRIMARY KEY (session_id, revision, keyframe_id),
        FOREIGN KEY (session_id, revision) REFERENCES trajectory_revisions(session_id, revision) ON DELETE CASCADE
    ) WITHOUT ROWID;
    -- Global place descriptors, with the model, weights hash and settings that made them.
    CREATE TABLE descriptors (
        session_id  TEXT NOT NULL,
        keyframe_id INTEGER NOT NULL,
        model_id    TEXT NOT NULL,
        dim         INTEGER NOT NULL,
        dtype       TEXT NOT NULL,          -- f32 | f16
        data        BLOB NOT NULL,
        PRIMARY KEY (session_id, keyframe_id, model_id),
        FOREIGN KEY (session_id, keyframe_id) REFERENCES keyframes(session_id, keyframe_id) ON DELETE CASCADE
    ) WITHOUT ROWID;
    -- Local features (DISK keypoints, scores, descriptors) cached per keyframe.
    CREATE TABLE local_features (
        session_id  TEXT NOT NULL,
        keyframe_id INTEGER NOT NULL,
        model_id    TEXT NOT NULL,
        data        BLOB NOT NULL,
        PRIMARY KEY (session_id, keyframe_id, model_id),
        FOREIGN KEY (session_id, keyframe_id) REFERENCES keyframes(session_id, keyframe_id) ON DELETE CASCADE
    ) WITHOUT ROWID;
    -- Loop constraints, accepted or rejected, with the measured Sim(3) match_from_query.
    CREATE TABLE loops (
        id          INTEGER PRIMARY KEY AUTOINCREMENT,
        session_id  TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
        query_keyframe_id INTEGER NOT NULL,
        match_session_id  TEXT NOT NULL,
        match_keyframe_id INTEGER NOT NULL,
        tx REAL, ty REAL, tz REAL, qx REAL, qy REAL, qz REAL, qw REAL, scale REAL,
        inliers     INTEGER NOT NULL,
        similarity  REAL NOT NULL,
        status      TEXT NOT NULL,
        reason      TEXT NOT NULL,
        created_at  REAL NOT NULL
    );
    CREATE INDEX loops_by_session ON loops(session_id);
    "#,
    // 2: the loop-closure pipeline: the revision a client had applied to each pose, one row per
    // place query, the per-session selection state, and session alignments within a map.
    r#"
    ALTER TABLE client_poses ADD COLUMN applied_revision INTEGER NOT NULL DEFAULT 0;
    CREATE INDEX loops_by_match_session ON loops(match_session_id);
    -- One row per queried keyframe: its best valid candidate, the threshold and the decision.
    CREATE TABLE place_queries (
        session_id  TEXT NOT NULL,
        keyframe_id INTEGER NOT NULL,
        model_id    TEXT NOT NULL,
        match_session_id  TEXT,
        match_keyframe_id INTEGER,
        score       REAL,
        threshold   REAL,
        decision    TEXT NOT NULL,
        created_at  REAL NOT NULL,
        PRIMARY KEY (session_id, keyframe_id),
        FOREIGN KEY (session_id, keyframe_id) REFERENCES keyframes(session_id, keyframe_id) ON DELETE CASCADE
    ) WITHOUT ROWID;
    -- Candidate-selection state (threshold, streak) of a session, as JSON.
    CREATE TABLE pipeline_state (
        session_id  TEXT PRIMARY KEY REFERENCES sessions(id) ON DELETE CASCADE,
        model_id    TEXT NOT NULL,
        state       TEXT NOT NULL,
        updated_at  REAL NOT NULL
    );
    -- map_from_session of sessions aligned by an inter-session loop.
    CREATE TABLE session_alignments (
        session_id  TEXT PRIMARY KEY REFERENCES sessions(id) ON DELETE CASCADE,
        reference_session_id TEXT NOT NULL,
        tx REAL NOT NULL, ty REAL NOT NULL, tz REAL NOT NULL,
        qx REAL NOT NULL, qy REAL NOT NULL, qz REAL NOT NULL, qw REAL NOT NULL,
        scale REAL NOT NULL,
        updated_at REAL NOT NULL
    );
    "#,
    // 3: whether a loop's 3-D points came from the client's depth (its translation and scale are
    // metric) or from triangulation; loops stored before are triangulated as far as is known.
    r#"
    ALTER TABLE loops ADD COLUMN depth_lifted INTEGER NOT NULL DEFAULT 0;
    "#,
    // 4: the odometry noise a client declared for its session (NULL: the server's default).
    r#"
    ALTER TABLE sessions ADD COLUMN odometry_sigma_t REAL;
    ALTER TABLE sessions ADD COLUMN odometry_sigma_r REAL;
    ALTER TABLE sessions ADD COLUMN odometry_sigma_s REAL;
    "#,
    // 5: bearer tokens (issue 29) and the readiness probe's row: SHA-256 of the secret only; `maps` a JSON array of map names
    // (empty: every map). Revoked tokens are kept, so that `auto` authentication never reopens.
    r#"
    CREATE TABLE tokens (
        id            TEXT PRIMARY KEY,
        name          TEXT NOT NULL,
        role          TEXT NOT NULL,
        maps          TEXT NOT NULL,
        secret_sha256 BLOB NOT NULL,
        created_at    REAL NOT NULL,
        expires_at    REAL,
        revoked_at    REAL
    ) WITHOUT ROWID;
    -- One row rewritten by the readiness probe: the store can still commit.
    CREATE TABLE health (
        id          INTEGER PRIMARY KEY CHECK (id = 1),
        probed_at   REAL NOT NULL
    );
    "#,
    // 6: the newest loop id an optimisation's graph held, so that a restart redoes only an
    // optimisation that a newer loop still waits for (revisions from before: 0, redone once).
    r#"
    ALTER TABLE trajectory_revisions ADD COLUMN through_loop_id INTEGER NOT NULL DEFAULT 0;
    "#,
    // 7: pose updates (a client's bundle adjustment moved keyframes it had sent): the scale the
    // client had applied to the keyframe when it computed the pose, and when a PoseUpdate last
    // changed it (NULL: never), so that a restart redoes an optimisation that updates wait for.
    r#"
    ALTER TABLE client_poses ADD COLUMN scale REAL NOT NULL DEFAULT 1.0;
    ALTER TABLE client_poses ADD COLUMN pose_updated_at REAL;
    "#,
    // 8: maps as objects of their own (issue 38): labels given at creation or by an update, as a
    // JSON object of strings.
    r#"
    ALTER TABLE maps ADD COLUMN metadata TEXT NOT NULL DEFAULT '{}';
    "#,
];

/// Brings the database to the newest schema version.
pub fn migrate(conn: &mut Connection) -> Result<()> {
    let version: i64 = conn.query_row("PRAGMA user_version", [], |r| r.get(0))?;
    let newest = MIGRATIONS.len() as i64;
    if version > newest {
        return Err(Error::Storage(format!(
            "the database has schema version {version}, this loopd knows up to {newest}: use a newer loopd"
        )));
    }
    let tx = conn.transaction()?;
    for (i, sql) in MIGRATIONS.iter().enumerate().skip(version as usize) {
        tx.execute_batch(sql)?;
        tx.pragma_update(None, "user_version", (i + 1) as i64)?;
    }
    tx.commit()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A version-2 database (before `depth_lifted`) migrates with its loops intact, each read
    /// back as triangulated, and its sessions without declared odometry noise; a database newer than this loopd is refused by name.
    #[test]
    fn a_version_2_database_keeps_its_loops() {
        let mut c = Connection::open_in_memory().unwrap();
        for sql in &MIGRATIONS[..2] {
            c.execute_batch(sql).unwrap();
        }
        c.pragma_update(None, "user_version", 2).unwrap();
        c.execute_batch(
            "INSERT INTO maps VALUES ('m', 0);
             INSERT INTO sessions VALUES ('s', 'n', 'm', 500, 500, 320, 240, '[]', 640, 480, 0);",
        )
        .unwrap();
        c.execute(
            "INSERT INTO loops(session_id, query_keyframe_id, match_session_id, match_keyframe_id,
                 tx, ty, tz, qx, qy, qz, qw, scale, inliers, similarity, status, reason, created_at)
             VALUES ('s', 75, 's', 11, 0.1, 0.2, 0.3, 0, 0, 0, 1, 0.5, 66, 0.14, 'accepted', '', 0)",
            [],
        )
        .unwrap();
        migrate(&mut c).unwrap();
        let v: i64 = c
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .unwrap();
        assert_eq!(v, MIGRATIONS.len() as i64);
        let loops = super::super::rows::loops(&c, "s").unwrap();
        assert_eq!(loops.len(), 1);
        let l = &loops[0];
        assert_eq!(
            (l.query_keyframe_id, l.match_keyframe_id, l.inliers),
            (75, 11, 66)
        );
        assert_eq!(l.match_from_query.as_ref().unwrap().scale, 0.5);
        assert!(!l.depth_lifted);
        let s = super::super::rows::session(&c, "s").unwrap().unwrap();
        assert_eq!(
            s.odometry_noise, None,
            "sessions from before version 4 declared none"
        );

        let metadata: String = c
            .query_row("SELECT metadata FROM maps WHERE name = 'm'", [], |r| {
                r.get(0)
            })
            .unwrap();
        assert_eq!(metadata, "{}", "maps from before version 8 carry no labels");

        c.pragma_update(None, "user_version", MIGRATIONS.len() as i64 + 1)
            .unwrap();
        let e = migrate(&mut c).unwrap_err().to_string();
        assert!(e.contains("use a newer loopd"), "{e}");
    }
}
