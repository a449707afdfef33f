// The page's WebSocket to the studio server (docs/studio.md): the token in the first message (never a cookie or the
// URL), requests with ids, messages by type, and reconnecting by itself with a growing delay when the server goes
// away; not when it refused the token (a new run has a new one: reconnecting cannot help).
const REFUSED = 4403;  // the server's close code for a wrong or missing token

export class Connection {
  constructor(url, token, { onOpen, onClose, onRefused } = {}) {
    this.url = url;
    this.token = token;
    this.handlers = new Map();
    this.pending = new Map();
    this.nextId = 1;
    this.delay = 250;
    this.onOpen = onOpen || (() => {});
    this.onClose = onClose || (() => {});
    this.onRefused = onRefused || (() => {});
    this.ws = null;
    this.connect();
  }

  connect() {
    const ws = new WebSocket(this.url);
    this.ws = ws;
    ws.onopen = () => {
      ws.send(JSON.stringify({ type: "auth", token: this.token }));
      this.delay = 250;
      this.onOpen();
    };
    ws.onmessage = (event) => this.dispatch(event.data);
    ws.onclose = (event) => {
      for (const { reject } of this.pending.values()) reject(new Error("the connection to the studio closed"));
      this.pending.clear();
      if (event.code === REFUSED) { this.onRefused(event.reason); return; }
      this.onClose(this.delay);
      setTimeout(() => this.connect(), this.delay);
      this.delay = Math.min(5000, this.delay * 2);
    };
  }

  get open() { return this.ws && this.ws.readyState === WebSocket.OPEN; }

  on(type, handler) { this.handlers.set(type, handler); }

  dispatch(text) {
    let msg;
    try { msg = JSON.parse(text); } catch { return; }
    if ((msg.type === "reply" || msg.type === "error") && this.pending.has(msg.id)) {
      const { resolve, reject } = this.pending.get(msg.id);
      this.pending.delete(msg.id);
      if (msg.type === "reply") resolve(msg); else reject(Object.assign(new Error(msg.message), msg));
      return;
    }
    const handler = this.handlers.get(msg.type);
    if (handler) handler(msg);
  }

  // Send a message without waiting; returns its id (errors still come back, to the "error" handler).
  send(type, fields = {}) {
    const id = this.nextId++;
    if (this.open) this.ws.send(JSON.stringify({ type, id, ...fields }));
    return id;
  }

  // Send a message and resolve with its reply (reject with its error, which carries code and message).
  request(type, fields = {}) {
    if (!this.open) return Promise.reject(new Error("not connected to the studio server"));
    const id = this.nextId++;
    const promise = new Promise((resolve, reject) => this.pending.set(id, { resolve, reject }));
    this.ws.send(JSON.stringify({ type, id, ...fields }));
    return promise;
  }

  sendRaw(text) { if (this.open) this.ws.send(text); }
}
