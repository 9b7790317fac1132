//! The controller's tuning service (iceoryx2 request-response on `tune`).

use super::*;

/// The controller's side of `tune` (iceoryx2 request-response): `eha set` and `eha get`.
pub type TuneServer = iceoryx2::port::server::Server<Ipc, TuneRequest, (), TuneReply, ()>;
pub type TuneClient = iceoryx2::port::client::Client<Ipc, TuneRequest, (), TuneReply, ()>;

impl Bus {
    fn tune_service(
        &self,
        create: bool,
    ) -> Result<
        iceoryx2::service::port_factory::request_response::PortFactory<
            Ipc,
            TuneRequest,
            (),
            TuneReply,
            (),
        >,
        BusError,
    > {
        let name = self.service_name("tune");
        let sname = ServiceName::new(&name).map_err(|e| iox(format!("service name {name}"), e))?;
        // iceoryx2 checks the payload types by name ("eha::TuneRequest/1") and size.
        let builder = self
            .node
            .service_builder(&sname)
            .request_response::<TuneRequest, TuneReply>()
            .max_servers(1)
            .max_clients(4)
            .max_nodes(MAX_NODES)
            .max_active_requests_per_client(1)
            .max_response_buffer_size(1);
        if create {
            builder
                .open_or_create()
                .map_err(|e| iox(format!("service {name}"), e))
        } else {
            builder.open().map_err(|e| {
                iox(
                    format!("service {name}"),
                    format!("{e:?}: is a controller running on rig {}?", self.rig_id),
                )
            })
        }
    }

    /// The controller's tuning server.
    pub fn tune_server(&self) -> Result<TuneServer, BusError> {
        self.tune_service(true)?
            .server_builder()
            .create()
            .map_err(|e| iox("tune server", e))
    }

    /// A client of a running controller's tuning server; fails if no controller runs.
    pub fn tune_client(&self) -> Result<TuneClient, BusError> {
        self.tune_service(false)?
            .client_builder()
            .create()
            .map_err(|e| iox("tune client", e))
    }

    /// Sends `request` to the controller's tuning server and waits up to `patience` for its
    /// reply: `eha set`/`get` on this machine, and the bridge for one on another.
    pub fn ask_controller(
        &self,
        request: TuneRequest,
        patience: Duration,
    ) -> Result<TuneReply, TuneError> {
        let client = self.tune_client().map_err(|_| TuneError::NoController {
            rig_id: self.rig_id.clone(),
            service: self.service_name("tune"),
        })?;
        let pending = client
            .send_copy(request)
            .map_err(|e| TuneError::Bus(iox("tune request", e)))?;
        let t0 = std::time::Instant::now();
        while t0.elapsed() < patience {
            if let Some(reply) = pending
                .receive()
                .map_err(|e| TuneError::Bus(iox("tune reply", e)))?
            {
                return Ok(*reply);
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        Err(TuneError::NoAnswer {
            rig_id: self.rig_id.clone(),
            seconds: patience.as_secs_f64(),
        })
    }
}

/// Why a tuning request got no reply.
#[derive(Debug, thiserror::Error)]
pub enum TuneError {
    #[error("no controller runs on rig {rig_id} (service {service})")]
    NoController { rig_id: String, service: String },
    #[error(
        "the controller of rig {rig_id} did not answer within {seconds:.0} s (is the station ticking?)"
    )]
    NoAnswer { rig_id: String, seconds: f64 },
    #[error(transparent)]
    Bus(BusError),
}
