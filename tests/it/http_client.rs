//! A small HTTP/1.1 client for the tests, on hyper (already in the server's dependency graph),
//! so the tests add no crate whose features would differ from the server build's and force
//! every dependency to be compiled twice (reqwest pulls url/idna and changes syn's, tower's and
//! hyper-util's features).

use bytes::Bytes;
use http_body_util::{BodyExt, Full};
use hyper::{Method, Request, StatusCode};
use hyper_util::client::legacy::Client as HyperClient;
use hyper_util::client::legacy::connect::HttpConnector;
use hyper_util::rt::TokioExecutor;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// A client to the test servers on loopback.
#[derive(Clone)]
pub struct Client {
    inner: HyperClient<HttpConnector, Full<Bytes>>,
}

impl Default for Client {
    fn default() -> Self {
        Self::new()
    }
}

impl Client {
    pub fn new() -> Self {
        Self {
            inner: HyperClient::builder(TokioExecutor::new()).build_http(),
        }
    }

    fn request(&self, method: Method, url: impl AsRef<str>) -> RequestBuilder {
        RequestBuilder {
            client: self.clone(),
            method,
            url: url.as_ref().to_string(),
            headers: Vec::new(),
            body: Vec::new(),
        }
    }

    pub fn get(&self, url: impl AsRef<str>) -> RequestBuilder {
        self.request(Method::GET, url)
    }

    pub fn post(&self, url: impl AsRef<str>) -> RequestBuilder {
        self.request(Method::POST, url)
    }

    pub fn delete(&self, url: impl AsRef<str>) -> RequestBuilder {
        self.request(Method::DELETE, url)
    }

    pub fn patch(&self, url: impl AsRef<str>) -> RequestBuilder {
        self.request(Method::PATCH, url)
    }

    /// `GET url` as JSON (panics on a transport error or a body that is not JSON).
    pub async fn get_json<T: DeserializeOwned>(&self, url: impl AsRef<str>) -> T {
        self.get(url).send().await.unwrap().json().await.unwrap()
    }

    /// `GET url` as text (panics on a transport error).
    pub async fn get_text(&self, url: impl AsRef<str>) -> String {
        self.get(url).send().await.unwrap().text().await.unwrap()
    }
}

/// One request being built.
pub struct RequestBuilder {
    client: Client,
    method: Method,
    url: String,
    headers: Vec<(String, String)>,
    body: Vec<u8>,
}

impl RequestBuilder {
    pub fn header(mut self, name: &str, value: &str) -> Self {
        self.headers.push((name.to_string(), value.to_string()));
        self
    }

    pub fn body(mut self, body: Vec<u8>) -> Self {
        self.body = body;
        self
    }

    /// A JSON body (and its content type).
    pub fn json<T: Serialize + ?Sized>(self, value: &T) -> Self {
        self.header("content-type", "application/json")
            .body(serde_json::to_vec(value).expect("serialisable"))
    }

    /// Sends the request; the whole response body is read.
    pub async fn send(self) -> Result<Response, String> {
        let mut req = Request::builder().method(self.method).uri(&self.url);
        for (k, v) in &self.headers {
            req = req.header(k, v);
        }
        let req = req
            .body(Full::new(Bytes::from(self.body)))
            .map_err(|e| format!("request to {}: {e}", self.url))?;
        let resp = self
            .client
            .inner
            .request(req)
            .await
            .map_err(|e| format!("request to {}: {e}", self.url))?;
        let status = resp.status();
        let headers = resp.headers().clone();
        let body = resp
            .into_body()
            .collect()
            .await
            .map_err(|e| format!("body of {}: {e}", self.url))?
            .to_bytes();
        Ok(Response {
            status,
            headers,
            body,
        })
    }
}

/// A response with its whole body.
pub struct Response {
    status: StatusCode,
    headers: hyper::HeaderMap,
    body: Bytes,
}

impl Response {
    pub fn status(&self) -> StatusCode {
        self.status
    }

    pub fn headers(&self) -> &hyper::HeaderMap {
        &self.headers
    }

    pub async fn json<T: DeserializeOwned>(self) -> Result<T, String> {
        serde_json::from_slice(&self.body).map_err(|e| {
            format!(
                "response ({}) is not the expected JSON: {e}: {}",
                self.status,
                String::from_utf8_lossy(&self.body)
            )
        })
    }

    pub async fn text(self) -> Result<String, String> {
        String::from_utf8(self.body.to_vec()).map_err(|e| e.to_string())
    }

    pub async fn bytes(self) -> Result<Bytes, String> {
        Ok(self.body)
    }
}
