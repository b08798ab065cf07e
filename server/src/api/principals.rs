//! The Principals service: admins add and revoke principals, issue and revoke tokens, grant
//! and revoke roles. Each change is an event of the `$principals` stream with the admin as its actor.

use std::sync::Arc;

use seeswitch_proto::v1 as pb;
use tonic::{Request, Response, Status};

use super::blocking;
use super::convert::actor_of;
use crate::command_ids;
use crate::principals::{
    Principal, PrincipalCommand, PrincipalError, PrincipalOutcome, Principals, Refusal, Role,
    RoleWire, TokenInfo,
};

/// Serves `seeswitch.v1.Principals`.
pub struct PrincipalsService {
    principals: Arc<Principals>,
}

impl PrincipalsService {
    /// The service over `principals`.
    pub fn new(principals: Arc<Principals>) -> Self {
        PrincipalsService { principals }
    }

    /// Executes `cmd` as `actor` under the request's `command_id` (empty: a fresh one).
    async fn run(
        &self,
        actor: String,
        cmd: PrincipalCommand,
        command_id: String,
    ) -> Result<PrincipalOutcome, Status> {
        let p = self.principals.clone();
        let command_id = match command_id.is_empty() {
            true => command_ids::fresh("principal"),
            false => super::convert::command_id(command_id)?,
        };
        blocking(move || {
            p.execute_as(cmd, &actor, &command_id)
                .map_err(principal_status)
        })
        .await
    }
}

/// The status for a refused or failed principal change.
pub fn principal_status(e: PrincipalError) -> Status {
    match e {
        PrincipalError::Refused(r) => refusal_status(r),
        PrincipalError::CommandIdReused(_) => Status::already_exists(e.to_string()),
        PrincipalError::Store(s) => super::store_status(s),
        PrincipalError::Corrupt { .. } => Status::data_loss(e.to_string()),
    }
}

/// The status for a change the directory refused: the caller's to fix.
fn refusal_status(r: Refusal) -> Status {
    match r {
        Refusal::InvalidName(_)
        | Refusal::ReservedName(_)
        | Refusal::UnknownRole(_)
        | Refusal::NoRoles
        | Refusal::ExpiredAlready(_) => Status::invalid_argument(r.to_string()),
        Refusal::AlreadyExists(_) => Status::already_exists(r.to_string()),
        Refusal::UnknownPrincipal(_) | Refusal::UnknownToken(_) => Status::not_found(r.to_string()),
        Refusal::NoChange(_) | Refusal::Revoked(_) | Refusal::LastAdmin(_) => {
            Status::failed_precondition(r.to_string())
        }
    }
}

fn role(v: i32) -> Result<Role, Status> {
    Role::from_pb(v).map_err(refusal_status)
}

fn expiry(us: i64) -> Option<i64> {
    (us != 0).then_some(us)
}

fn tokens_to_pb(tokens: &[TokenInfo]) -> Vec<pb::TokenInfo> {
    tokens
        .iter()
        .map(|t| pb::TokenInfo {
            token_id: t.id.clone(),
            expires_at_us: t.expires_at_us.unwrap_or(0),
            revoked: t.revoked,
        })
        .collect()
}

fn info(principal: &Principal, tokens: &[TokenInfo]) -> pb::PrincipalInfo {
    pb::PrincipalInfo {
        name: principal.name.clone(),
        roles: principal.roles.iter().map(|r| r.to_pb() as i32).collect(),
        tokens: tokens_to_pb(tokens),
        revoked: principal.revoked,
    }
}

fn issued(o: PrincipalOutcome) -> Result<pb::IssuedToken, Status> {
    let t = o
        .issued
        .ok_or_else(|| Status::internal("a token-issuing command issued no token"))?;
    Ok(pb::IssuedToken {
        principal: t.principal,
        token_id: t.id,
        token: t.token,
        expires_at_us: t.expires_at_us.unwrap_or(0),
    })
}

#[tonic::async_trait]
impl pb::principals_server::Principals for PrincipalsService {
    async fn add_principal(
        &self,
        req: Request<pb::AddPrincipalRequest>,
    ) -> Result<Response<pb::IssuedToken>, Status> {
        let actor = actor_of(&req)?;
        let r = req.into_inner();
        let roles = r.roles.into_iter().map(role).collect::<Result<_, _>>()?;
        let cmd = PrincipalCommand::Add {
            name: r.name,
            roles,
            expires_at_us: expiry(r.token_expires_at_us),
        };
        Ok(Response::new(issued(
            self.run(actor, cmd, r.command_id).await?,
        )?))
    }

    async fn issue_token(
        &self,
        req: Request<pb::IssueTokenRequest>,
    ) -> Result<Response<pb::IssuedToken>, Status> {
        let actor = actor_of(&req)?;
        let r = req.into_inner();
        let cmd = PrincipalCommand::Issue {
            name: r.name,
            expires_at_us: expiry(r.expires_at_us),
        };
        Ok(Response::new(issued(
            self.run(actor, cmd, r.command_id).await?,
        )?))
    }

    async fn revoke_token(
        &self,
        req: Request<pb::RevokeTokenRequest>,
    ) -> Result<Response<pb::PrincipalInfo>, Status> {
        let actor = actor_of(&req)?;
        let r = req.into_inner();
        let cmd = PrincipalCommand::RevokeToken { id: r.token_id };
        let o = self.run(actor, cmd, r.command_id).await?;
        Ok(Response::new(info(&o.principal, &o.tokens)))
    }

    async fn grant_role(
        &self,
        req: Request<pb::RoleRequest>,
    ) -> Result<Response<pb::PrincipalInfo>, Status> {
        let actor = actor_of(&req)?;
        let r = req.into_inner();
        let cmd = PrincipalCommand::Grant {
            name: r.name,
            role: role(r.role)?,
        };
        let o = self.run(actor, cmd, r.command_id).await?;
        Ok(Response::new(info(&o.principal, &o.tokens)))
    }

    async fn revoke_role(
        &self,
        req: Request<pb::RoleRequest>,
    ) -> Result<Response<pb::PrincipalInfo>, Status> {
        let actor = actor_of(&req)?;
        let r = req.into_inner();
        let cmd = PrincipalCommand::Revoke {
            name: r.name,
            role: role(r.role)?,
        };
        let o = self.run(actor, cmd, r.command_id).await?;
        Ok(Response::new(info(&o.principal, &o.tokens)))
    }

    async fn revoke_principal(
        &self,
        req: Request<pb::RevokePrincipalRequest>,
    ) -> Result<Response<pb::PrincipalInfo>, Status> {
        let actor = actor_of(&req)?;
        let r = req.into_inner();
        let cmd = PrincipalCommand::RevokePrincipal { name: r.name };
        let o = self.run(actor, cmd, r.command_id).await?;
        Ok(Response::new(info(&o.principal, &o.tokens)))
    }

    async fn list_principals(
        &self,
        _req: Request<pb::ListPrincipalsRequest>,
    ) -> Result<Response<pb::ListPrincipalsResponse>, Status> {
        let p = self.principals.clone();
        let all = blocking(move || p.list().map_err(principal_status)).await?;
        Ok(Response::new(pb::ListPrincipalsResponse {
            principals: all
                .into_iter()
                .map(|(principal, tokens)| info(&principal, &tokens))
                .collect(),
        }))
    }
}
