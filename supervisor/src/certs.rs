//! `pantograph certs`: the deployment's CA and one certificate per identity of the manifests
//! ([`crate::identities`]), with rcgen.
//!
//! `<out>/ca/` holds the CA's key and certificate: it never leaves the machine that made it.
//! `<out>/<host>/` holds what that host needs and nothing else: `ca.pem` and, for each of its
//! identities, `<identity>.pem` and `<identity>.key`. Keys are 0600 and folders 0700. A CA
//! already in `<out>/ca/` (from an earlier run) signs the new certificates, so a host or a
//! robot can be added without issuing the others again.

use std::io::Write;
use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose,
};

use crate::identities::{Identities, Identity};

/// The CA's common name.
const CA_NAME: &str = "pantograph-ca";
/// How long the certificates are valid, in days (as the CA/Browser forum's old limit).
pub const VALID_DAYS: i64 = 825;

/// Why certificates could not be written.
#[derive(Debug, thiserror::Error)]
pub enum CertsError {
    /// What the manifests or the output folder lack.
    #[error("{0}")]
    Manifest(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{what}: {source}")]
    Rcgen { what: String, source: rcgen::Error },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CertsError + '_ {
    move |source| CertsError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn rc(what: impl Into<String>) -> impl FnOnce(rcgen::Error) -> CertsError {
    let what = what.into();
    move |source| CertsError::Rcgen { what, source }
}

/// What was written, by host.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Written {
    pub ca: PathBuf,
    /// Whether the CA was made now (false: an earlier run's signed the certificates).
    pub new_ca: bool,
    pub hosts: Vec<(String, Vec<String>)>,
}

fn private_dir(dir: &Path) -> Result<(), CertsError> {
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(dir)
        .map_err(io(dir))?;
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700)).map_err(io(dir))
}

fn write(path: &Path, text: &str, mode: u32) -> Result<(), CertsError> {
    let _ = std::fs::remove_file(path);
    let mut file = std::fs::OpenOptions::new()
        .create_new(true)
        .write(true)
        .mode(mode)
        .open(path)
        .map_err(io(path))?;
    file.write_all(text.as_bytes()).map_err(io(path))
}

/// Days since 1970-01-01 as (year, month, day), proleptic Gregorian (Howard Hinnant's
/// `civil_from_days`).
fn civil(days: i64) -> (i32, u8, u8) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = (doy - (153 * mp + 2) / 5 + 1) as u8;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u8;
    let year = (yoe + era * 400 + i64::from(month <= 2)) as i32;
    (year, month, day)
}

/// Valid from yesterday (clocks differ) for [`VALID_DAYS`].
fn validity(params: &mut CertificateParams) {
    let today = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| (d.as_secs() / 86_400) as i64);
    let (y, m, d) = civil(today - 1);
    params.not_before = rcgen::date_time_ymd(y, m, d);
    let (y, m, d) = civil(today + VALID_DAYS);
    params.not_after = rcgen::date_time_ymd(y, m, d);
}

fn named(name: &str) -> DistinguishedName {
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, name);
    dn
}

/// The CA's parameters: the same on every run, so that a CA key kept in `<out>/ca/` signs as
/// the CA certificate it made says.
fn ca_params() -> CertificateParams {
    let mut params = CertificateParams::default();
    params.distinguished_name = named(CA_NAME);
    params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    params
}

/// The CA of `<out>/ca/`: the one there, or a new one written there.
fn ca(dir: &Path) -> Result<(Issuer<'static, KeyPair>, String, bool), CertsError> {
    private_dir(dir)?;
    let (key_path, pem_path) = (dir.join("ca.key"), dir.join("ca.pem"));
    if key_path.is_file() != pem_path.is_file() {
        let (has, lacks) = if key_path.is_file() {
            (&key_path, &pem_path)
        } else {
            (&pem_path, &key_path)
        };
        return Err(CertsError::Manifest(format!(
            "{} is there but not {}: restore it, or remove {} to make a new CA (every certificate issued so far would then be refused)",
            has.display(),
            lacks.display(),
            dir.display()
        )));
    }
    if key_path.is_file() && pem_path.is_file() {
        let key_pem = std::fs::read_to_string(&key_path).map_err(io(&key_path))?;
        let cert_pem = std::fs::read_to_string(&pem_path).map_err(io(&pem_path))?;
        let key = KeyPair::from_pem(&key_pem).map_err(rc(key_path.display().to_string()))?;
        return Ok((Issuer::new(ca_params(), key), cert_pem, false));
    }
    let key = KeyPair::generate().map_err(rc("the CA's key"))?;
    let mut params = ca_params();
    validity(&mut params);
    let cert = params.self_signed(&key).map_err(rc("the CA"))?;
    write(&key_path, &key.serialize_pem(), 0o600)?;
    write(&pem_path, &cert.pem(), 0o644)?;
    Ok((Issuer::new(ca_params(), key), cert.pem(), true))
}

/// One identity's certificate, signed by `issuer`: a server and client certificate for the
/// router (valid for `router_names`), a client certificate for every other identity.
fn issue(
    identity: &Identity,
    router_names: &[String],
    issuer: &Issuer<'_, KeyPair>,
) -> Result<(String, String), CertsError> {
    let name = identity.name();
    let sans = match identity {
        Identity::Router => router_names.to_vec(),
        _ => vec![name.clone()],
    };
    let mut params = CertificateParams::new(sans).map_err(rc(format!("{name}'s names")))?;
    params.distinguished_name = named(&name);
    params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    params.extended_key_usages = match identity {
        Identity::Router => vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ],
        _ => vec![ExtendedKeyUsagePurpose::ClientAuth],
    };
    params.use_authority_key_identifier_extension = true;
    validity(&mut params);
    let key = KeyPair::generate().map_err(rc(format!("{name}'s key")))?;
    let cert = params.signed_by(&key, issuer).map_err(rc(&name))?;
    Ok((cert.pem(), key.serialize_pem()))
}

/// Writes the CA (or reuses the one in `<out>/ca/`) and every host's folder.
pub fn write_all(ids: &Identities, out: &Path) -> Result<Written, CertsError> {
    private_dir(out)?;
    let ca_dir = out.join("ca");
    let (issuer, ca_pem, new_ca) = ca(&ca_dir)?;
    let router_names: Vec<String> = ids.router_names.iter().cloned().collect();
    let mut hosts = Vec::new();
    for (host, identities) in &ids.hosts {
        if identities.is_empty() {
            continue;
        }
        let dir = out.join(host);
        private_dir(&dir)?;
        write(&dir.join("ca.pem"), &ca_pem, 0o644)?;
        let mut names = Vec::new();
        for identity in identities {
            let (pem, key) = issue(identity, &router_names, &issuer)?;
            let name = identity.name();
            write(&dir.join(format!("{name}.pem")), &pem, 0o644)?;
            write(&dir.join(format!("{name}.key")), &key, 0o600)?;
            names.push(name);
        }
        hosts.push((host.clone(), names));
    }
    Ok(Written {
        ca: ca_dir,
        new_ca,
        hosts,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::identities::tests::{site, SITE};
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn civil_dates() {
        assert_eq!(civil(0), (1970, 1, 1));
        assert_eq!(civil(20_443), (2025, 12, 21));
        assert_eq!(civil(11_016), (2000, 2, 29));
    }

    #[test]
    fn each_host_gets_its_identities_and_the_ca_key_stays_in_its_folder() {
        let ids = Identities::of(&[site("certs", SITE)]).unwrap();
        let out = std::env::temp_dir().join(format!("panto-certs-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let written = write_all(&ids, &out).unwrap();
        assert!(written.new_ca);
        let mode = |p: PathBuf| std::fs::metadata(&p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(out.join("ca")), 0o700);
        assert_eq!(mode(out.join("ca/ca.key")), 0o600);
        let files = |host: &str| -> Vec<String> {
            let mut f: Vec<String> = std::fs::read_dir(out.join(host))
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            f.sort();
            f
        };
        assert_eq!(
            files("b"),
            [
                "agent-b.key",
                "agent-b.pem",
                "ca.pem",
                "r0-observer.key",
                "r0-observer.pem"
            ]
        );
        for host in ["a", "b", "c"] {
            assert_eq!(mode(out.join(host)), 0o700);
            assert!(!files(host).contains(&"ca.key".to_string()), "{host}");
            for f in files(host) {
                let want = if f.ends_with(".key") { 0o600 } else { 0o644 };
                assert_eq!(mode(out.join(host).join(&f)), want, "{host}/{f}");
            }
        }
        // A CA folder missing half of itself is refused, not replaced.
        let pem = std::fs::read(out.join("ca/ca.pem")).unwrap();
        std::fs::remove_file(out.join("ca/ca.pem")).unwrap();
        let e = write_all(&ids, &out).unwrap_err().to_string();
        assert!(
            e.contains("ca.key is there but not") && e.contains("ca.pem"),
            "{e}"
        );
        std::fs::write(out.join("ca/ca.pem"), pem).unwrap();
        // A second run signs with the same CA.
        let ca = std::fs::read_to_string(out.join("ca/ca.pem")).unwrap();
        let again = write_all(&ids, &out).unwrap();
        assert!(!again.new_ca);
        assert_eq!(std::fs::read_to_string(out.join("b/ca.pem")).unwrap(), ca);
        let _ = std::fs::remove_dir_all(&out);
    }
}
