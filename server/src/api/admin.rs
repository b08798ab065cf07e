//! The Admin service: live backups of the running server's store.

use std::path::PathBuf;

use seeswitch_proto::v1 as pb;
use tonic::{Request, Response, Status};

use super::{blocking, AppState};
use seeswitch_store::backup::{backup, BackupError};

/// Serves `seeswitch.v1.Admin`.
pub struct AdminService {
    state: AppState,
    backup_dir: Option<PathBuf>,
}

impl AdminService {
    /// The service over `state`, writing backups under `backup_dir` (none: backups refused).
    pub fn new(state: AppState, backup_dir: Option<PathBuf>) -> Self {
        AdminService { state, backup_dir }
    }
}

fn backup_status(e: BackupError) -> Status {
    match e {
        BackupError::Store(s) => super::store_status(s),
        BackupError::Damaged(_) => Status::failed_precondition(e.to_string()),
        BackupError::Io { .. } => Status::internal(e.to_string()),
    }
}

#[tonic::async_trait]
impl pb::admin_server::Admin for AdminService {
    async fn backup(
        &self,
        req: Request<pb::BackupRequest>,
    ) -> Result<Response<pb::BackupResponse>, Status> {
        let root = self.backup_dir.clone().ok_or_else(|| {
            Status::failed_precondition(
                "this server was started without a backup directory: restart it with --backup-dir DIR",
            )
        })?;
        let name = req.into_inner().name;
        // A plain name, so a caller cannot write outside the backup directory.
        if name.is_empty()
            || name.len() > 128
            || name.starts_with('.')
            || !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "._-".contains(c))
        {
            return Err(Status::invalid_argument(
                "name: 1..=128 of A-Z a-z 0-9 . _ - not starting with '.', e.g. \"2026-12-12\"",
            ));
        }
        let dir = root.join(&name);
        if dir.exists() {
            return Err(Status::already_exists(format!(
                "backup {name} exists: pick another name"
            )));
        }
        let (store, blobs) = (self.state.store.clone(), self.state.blobs.clone());
        let path = dir.clone();
        let m = blocking(move || {
            backup(&*store, &*blobs, &path, &mut |done, total| {
                if done % 65_536 < 1024 || done == total {
                    tracing::info!(done, total, "backup");
                }
            })
            .map_err(backup_status)
        })
        .await?;
        tracing::info!(path = %dir.display(), position = m.position, blobs = m.blobs, "backup written");
        Ok(Response::new(pb::BackupResponse {
            path: dir.display().to_string(),
            position: m.position,
            blobs: m.blobs,
        }))
    }
}
