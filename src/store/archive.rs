//! Map archives and backups.
//!
//! **A map archive** is a SQLite database with loopd's schema (at the exporting loopd's
//! version) holding exactly one map: its row, its sessions, their keyframes with images and
//! depth, client poses, trajectory revisions with their poses, descriptors and local features
//! (each with the model id that made it), loops, place queries, selection states and session
//! alignments, plus a table `archive_manifest(key, value)`:
//!
//! | key              | value                                                        |
//! |------------------|--------------------------------------------------------------|
//! | `format`         | `loopd-map-archive`                                          |
//! | `format_version` | `1`                                                          |
//! | `schema_version` | the schema version of the tables (`PRAGMA user_version`)     |
//! | `map`            | the map's name                                               |
//! | `exported_at`    | seconds since the Unix epoch                                 |
//! | `loopd_version`  | the version of the loopd that wrote it                       |
//! | `descriptor_models` | JSON object: model id → descriptors stored                |
//!
//! It is written in one read transaction of the source (a consistent snapshot, also while a
//! server writes), to a temporary file renamed into place after `fsync`. Import copies it in one
//! write transaction: the map gets its own name (or the one given), sessions keep their ids
//! (an id already stored is refused), and loops get new ids with the revisions' `through_loop_id`
//! renumbered to match. Descriptors of a model other than the server's are kept but unused: the
//! server describes such keyframes again with its own model when it next starts.
//!
//! **A backup** is a copy of the whole database by SQLite's online backup API in one step (one
//! read transaction: every commit before it began, nothing after), checked with
//! `PRAGMA integrity_check`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rusqlite::{Connection, OpenFlags, OptionalExtension, params};

use super::db::{Store, unix_now};
use super::schema;
use crate::error::{Error, Result};

/// The archive's `format` value.
pub const ARCHIVE_FORMAT: &str = "loopd-map-archive";
/// The archive format version this loopd writes and reads.
pub const ARCHIVE_VERSION: u32 = 1;

/// Tables of a map's rows keyed by `session_id`, in an order that satisfies their foreign keys
/// (`loops` are copied on their own, with new ids).
const SESSION_TABLES: &[&str] = &[
    "keyframes",
    "client_poses",
    "trajectory_revisions",
    "optimised_poses",
    "descriptors",
    "local_features",
    "place_queries",
    "pipeline_state",
    "session_alignments",
];

/// What an archive holds (its manifest and counts).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ArchiveInfo {
    /// The map's name in the archive.
    pub map: String,
    /// Schema version of its tables.
    pub schema_version: i64,
    /// When it was exported, seconds since the Unix epoch.
    pub exported_at: f64,
    /// The loopd that wrote it.
    pub loopd_version: String,
    /// Descriptors stored, per model id.
    pub descriptor_models: BTreeMap<String, u64>,
    /// Sessions.
    pub sessions: u64,
    /// Keyframes.
    pub keyframes: u64,
    /// Loops.
    pub loops: u64,
}

/// Column names of `table` in database `db` (`main` or an attached name), in order.
fn columns(c: &Connection, db: &str, table: &str) -> Result<Vec<String>> {
    let mut stmt = c.prepare(&format!("PRAGMA {db}.table_info({table})"))?;
    let cols = stmt
        .query_map([], |r| r.get::<_, String>(1))?
        .collect::<rusqlite::Result<Vec<_>>>()?;
    Ok(cols)
}

fn count(c: &Connection, sql: &str, p: impl rusqlite::Params) -> Result<u64> {
    Ok(c.query_row(sql, p, |r| r.get::<_, i64>(0))? as u64)
}

/// Writes `out` through a temporary file beside it, renamed into place after `fsync`.
fn into_place(tmp: &Path, out: &Path) -> Result<()> {
    std::fs::File::open(tmp)
        .and_then(|f| f.sync_all())
        .and_then(|_| std::fs::rename(tmp, out))
        .map_err(|e| Error::Storage(format!("cannot write {}: {e}", out.display())))
}

fn temp_beside(out: &Path) -> PathBuf {
    let mut name = out.file_name().unwrap_or_default().to_os_string();
    name.push(".partial");
    out.with_file_name(name)
}

fn uri(path: &Path, mode: &str) -> Result<String> {
    let abs = std::path::absolute(path)
        .map_err(|e| Error::Storage(format!("cannot resolve {}: {e}", path.display())))?;
    let s = abs.to_string_lossy();
    let escaped = s
        .replace('%', "%25")
        .replace('?', "%3f")
        .replace('#', "%23");
    Ok(format!("file:{escaped}?mode={mode}"))
}

/// Reads and checks an archive's manifest and counts (the archive's schema must be migrated).
fn archive_info(c: &Connection, db: &str) -> Result<ArchiveInfo> {
    let has_manifest: Option<String> = c
        .query_row(
            &format!("SELECT name FROM {db}.sqlite_master WHERE type = 'table' AND name = 'archive_manifest'"),
            [],
            |r| r.get(0),
        )
        .optional()?;
    if has_manifest.is_none() {
        return Err(Error::invalid(
            "archive",
            "is a SQLite file without an archive manifest: not a loopd map archive (make one with `loopd map export`)",
        ));
    }
    let get = |key: &str| -> Result<String> {
        c.query_row(
            &format!("SELECT value FROM {db}.archive_manifest WHERE key = ?1"),
            [key],
            |r| r.get(0),
        )
        .optional()?
        .ok_or_else(|| Error::invalid("archive", format!("its manifest has no `{key}`")))
    };
    if get("format")? != ARCHIVE_FORMAT {
        return Err(Error::invalid(
            "archive",
            format!("is not a {ARCHIVE_FORMAT}"),
        ));
    }
    let version: u32 = get("format_version")?
        .parse()
        .map_err(|_| Error::invalid("archive", "has an unreadable format_version"))?;
    if version > ARCHIVE_VERSION {
        return Err(Error::invalid(
            "archive",
            format!(
                "has format version {version}; this loopd reads up to {ARCHIVE_VERSION}: use a newer loopd"
            ),
        ));
    }
    let map = get("map")?;
    let models: BTreeMap<String, u64> = serde_json::from_str(&get("descriptor_models")?)
        .map_err(|e| Error::invalid("archive", format!("has unreadable descriptor_models: {e}")))?;
    Ok(ArchiveInfo {
        schema_version: get("schema_version")?.parse().unwrap_or(0),
        exported_at: get("exported_at")?.parse().unwrap_or(0.0),
        loopd_version: get("loopd_version")?,
        descriptor_models: models,
        sessions: count(c, &format!("SELECT COUNT(*) FROM {db}.sessions"), [])?,
        keyframes: count(c, &format!("SELECT COUNT(*) FROM {db}.keyframes"), [])?,
        loops: count(c, &format!("SELECT COUNT(*) FROM {db}.loops"), [])?,
        map,
    })
}

/// Copies every row of `table` whose `key` column is in `sessions` from `src` into `dst`,
/// setting the columns in `replace` to the given SQL expressions.
fn copy_rows(
    c: &Connection,
    src: &str,
    dst: &str,
    table: &str,
    filter: &str,
    replace: &[(&str, &str)],
    p: impl rusqlite::Params,
) -> Result<usize> {
    let cols = columns(c, src, table)?;
    let select: Vec<String> = cols
        .iter()
        .map(|col| {
            replace
                .iter()
                .find(|(name, _)| name == col)
                .map(|(_, expr)| expr.to_string())
                .unwrap_or_else(|| col.clone())
        })
        .collect();
    Ok(c.execute(
        &format!(
            "INSERT INTO {dst}.{table}({}) SELECT {} FROM {src}.{table} WHERE {filter}",
            cols.join(", "),
            select.join(", ")
        ),
        p,
    )?)
}

impl Store {
    /// Exports map `name` into a new archive file `out` (replaced if it exists); returns what
    /// it holds. `NotFound` when there is no such map.
    pub fn export_map(&self, name: &str, out: &Path) -> Result<ArchiveInfo> {
        let tmp = temp_beside(out);
        let _ = std::fs::remove_file(&tmp);
        let mut c = Connection::open(&tmp)
            .map_err(|e| Error::Storage(format!("cannot create {}: {e}", tmp.display())))?;
        schema::migrate(&mut c)?;
        c.execute_batch(
            "CREATE TABLE archive_manifest (key TEXT PRIMARY KEY, value TEXT NOT NULL);",
        )?;
        c.execute("ATTACH DATABASE ?1 AS src", [uri(self.path(), "ro")?])?;
        let result = (|| -> Result<ArchiveInfo> {
            let tx = c.transaction()?;
            let n = copy_rows(&tx, "src", "main", "maps", "name = ?1", &[], [name])?;
            if n == 0 {
                return Err(Error::NotFound {
                    kind: "map",
                    id: name.to_string(),
                });
            }
            copy_rows(&tx, "src", "main", "sessions", "map = ?1", &[], [name])?;
            let in_map = "session_id IN (SELECT id FROM main.sessions)";
            for table in SESSION_TABLES {
                copy_rows(&tx, "src", "main", table, in_map, &[], [])?;
            }
            copy_rows(&tx, "src", "main", "loops", in_map, &[], [])?;
            let mut models = BTreeMap::new();
            {
                let mut stmt = tx
                    .prepare("SELECT model_id, COUNT(*) FROM main.descriptors GROUP BY model_id")?;
                for r in
                    stmt.query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, i64>(1)?)))?
                {
                    let (m, n) = r?;
                    models.insert(m, n as u64);
                }
            }
            let version: i64 = tx.query_row("PRAGMA main.user_version", [], |r| r.get(0))?;
            let manifest = [
                ("format", ARCHIVE_FORMAT.to_string()),
                ("format_version", ARCHIVE_VERSION.to_string()),
                ("schema_version", version.to_string()),
                ("map", name.to_string()),
                ("exported_at", unix_now().to_string()),
                ("loopd_version", env!("CARGO_PKG_VERSION").to_string()),
                (
                    "descriptor_models",
                    serde_json::to_string(&models).map_err(|e| Error::Internal(e.to_string()))?,
                ),
            ];
            for (k, v) in manifest {
                tx.execute(
                    "INSERT INTO main.archive_manifest VALUES (?1, ?2)",
                    params![k, v],
                )?;
            }
            let info = archive_info(&tx, "main")?;
            tx.commit()?;
            Ok(info)
        })();
        let info = match result {
            Ok(i) => i,
            Err(e) => {
                drop(c);
                let _ = std::fs::remove_file(&tmp);
                return Err(e);
            }
        };
        c.execute("DETACH DATABASE src", [])?;
        drop(c);
        into_place(&tmp, out)?;
        Ok(info)
    }

    /// Imports an archive as map `rename` (or its own name) in one transaction; returns what
    /// it held. Refused, with nothing written, when the map name or one of its session ids is
    /// taken, or the file is not an archive this loopd reads.
    pub fn import_map(&self, archive: &Path, rename: Option<&str>) -> Result<ArchiveInfo> {
        // A private copy, migrated to this loopd's schema (the archive file is not changed).
        let dir = self.path().parent().unwrap_or(Path::new("."));
        let tmp = tempfile::Builder::new()
            .prefix("import-")
            .suffix(".sqlite3")
            .tempfile_in(dir)
            .map_err(|e| {
                Error::Storage(format!("cannot create a file in {}: {e}", dir.display()))
            })?;
        std::fs::copy(archive, tmp.path()).map_err(|e| {
            Error::invalid("archive", format!("cannot read {}: {e}", archive.display()))
        })?;
        {
            let mut c = Connection::open_with_flags(tmp.path(), OpenFlags::SQLITE_OPEN_READ_WRITE)
                .map_err(|e| {
                    Error::invalid("archive", format!("cannot open {}: {e}", archive.display()))
                })?;
            c.query_row("PRAGMA schema_version", [], |r| r.get::<_, i64>(0))
                .map_err(|e| {
                    Error::invalid(
                        "archive",
                        format!("{} is not a SQLite database: {e}", archive.display()),
                    )
                })?;
            archive_info(&c, "main")?;
            schema::migrate(&mut c)?;
        }
        let source = uri(tmp.path(), "ro")?;
        self.write(|c| {
            c.execute("ATTACH DATABASE ?1 AS arc", [source])?;
            let result = (|| -> Result<ArchiveInfo> {
                let info = archive_info(c, "arc")?;
                let name = rename.unwrap_or(&info.map).to_string();
                let tx = c.transaction()?;
                let taken: Option<i64> = tx
                    .query_row("SELECT 1 FROM main.maps WHERE name = ?1", [&name], |r| r.get(0))
                    .optional()?;
                if taken.is_some() {
                    return Err(Error::AlreadyExists {
                        kind: "map",
                        id: name,
                        reason: "a map of this name is stored; import with another name (--as NAME)".into(),
                    });
                }
                let clash: Option<String> = tx
                    .query_row(
                        "SELECT id FROM arc.sessions WHERE id IN (SELECT id FROM main.sessions) LIMIT 1",
                        [],
                        |r| r.get(0),
                    )
                    .optional()?;
                if let Some(id) = clash {
                    return Err(Error::AlreadyExists {
                        kind: "session",
                        id,
                        reason: "this archive's session is stored already (imported before?); \
                                 delete that map first"
                            .into(),
                    });
                }
                copy_rows(&tx, "arc", "main", "maps", "1", &[("name", "?1")], [&name])?;
                copy_rows(&tx, "arc", "main", "sessions", "1", &[("map", "?1")], [&name])?;
                for table in SESSION_TABLES {
                    copy_rows(&tx, "arc", "main", table, "1", &[], [])?;
                }
                // Loops get new ids, in their old order; revisions' through_loop_id follows.
                tx.execute_batch("CREATE TEMP TABLE loop_ids (old INTEGER PRIMARY KEY, new INTEGER NOT NULL)")?;
                let cols: Vec<String> = columns(&tx, "arc", "loops")?
                    .into_iter()
                    .filter(|c| c != "id")
                    .collect();
                let old_ids: Vec<i64> = {
                    let mut stmt = tx.prepare("SELECT id FROM arc.loops ORDER BY id")?;
                    stmt.query_map([], |r| r.get(0))?.collect::<rusqlite::Result<_>>()?
                };
                {
                    let list = cols.join(", ");
                    let mut insert = tx.prepare(&format!(
                        "INSERT INTO main.loops({list}) SELECT {list} FROM arc.loops WHERE id = ?1"
                    ))?;
                    let mut map_id = tx.prepare("INSERT INTO temp.loop_ids VALUES (?1, ?2)")?;
                    for old in old_ids {
                        insert.execute([old])?;
                        map_id.execute(params![old, tx.last_insert_rowid()])?;
                    }
                }
                tx.execute(
                    "UPDATE main.trajectory_revisions SET through_loop_id = COALESCE(
                         (SELECT MAX(new) FROM temp.loop_ids WHERE old <= trajectory_revisions.through_loop_id), 0)
                     WHERE session_id IN (SELECT id FROM arc.sessions)",
                    [],
                )?;
                tx.execute_batch("DROP TABLE temp.loop_ids")?;
                tx.commit()?;
                Ok(ArchiveInfo { map: name, ..info })
            })();
            c.execute("DETACH DATABASE arc", [])?;
            result
        })
    }

    /// What an archive holds, without importing it.
    pub fn inspect_archive(archive: &Path) -> Result<ArchiveInfo> {
        let c = Connection::open_with_flags(archive, OpenFlags::SQLITE_OPEN_READ_ONLY).map_err(
            |e| Error::invalid("archive", format!("cannot open {}: {e}", archive.display())),
        )?;
        archive_info(&c, "main")
    }

    /// Copies the whole database into `out` (replaced if it exists) with SQLite's online backup
    /// API in one step, then checks the copy's integrity; returns its size in bytes.
    pub fn backup(&self, out: &Path) -> Result<u64> {
        let tmp = temp_beside(out);
        let _ = std::fs::remove_file(&tmp);
        let result = self.read(|src| {
            let mut dst = Connection::open(&tmp)
                .map_err(|e| Error::Storage(format!("cannot create {}: {e}", tmp.display())))?;
            {
                let b = rusqlite::backup::Backup::new(src, &mut dst)?;
                // All pages in one step: one read transaction, so the copy is one snapshot.
                match b.step(-1)? {
                    rusqlite::backup::StepResult::Done => {}
                    other => {
                        return Err(Error::Storage(format!(
                            "the backup did not complete in one step ({other:?}); retry"
                        )));
                    }
                }
            }
            let ok: String = dst.query_row("PRAGMA integrity_check", [], |r| r.get(0))?;
            if ok != "ok" {
                return Err(Error::Storage(format!(
                    "the backup fails its integrity check: {ok}"
                )));
            }
            Ok(())
        });
        if let Err(e) = result {
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
        into_place(&tmp, out)?;
        Ok(std::fs::metadata(out).map(|m| m.len()).unwrap_or(0))
    }
}
