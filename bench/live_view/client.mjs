// Subscribe to every channel of a Foxglove WebSocket server with Foxglove's own client
// (@foxglove/ws-protocol) and count what arrives: messages and bytes per topic, and the
// simulated time that /stats reports. Prints one JSON object when done.
//
//   node client.mjs ws://127.0.0.1:8765 SECONDS
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const [url, seconds] = [process.argv[2], Number(process.argv[3] ?? "15")];
const topics = new Map(); // channel id -> topic
const counts = {}; // topic -> [messages, bytes]
const subscribed = new Map(); // subscription id -> channel id
let firstMs = null;
let lastMs = null;
const simT = []; // [first, last] simulated time seen on /stats
const decoder = new TextDecoder();

function connect(attempt) {
  const client = new FoxgloveClient({
    // The Foxglove SDK's server speaks foxglove.sdk.v1, the same protocol under the name
    // that the Foxglove app offers first.
    ws: new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]),
  });
  client.on("error", (err) => {
    if (firstMs !== null) return;
    if (attempt < 100) setTimeout(() => connect(attempt + 1), 200);
    else {
      process.stderr.write(`cannot connect to ${url}: ${err}\n`);
      process.exit(1);
    }
  });
  client.on("open", () => {
    setTimeout(() => {
      client.close();
      finish();
    }, seconds * 1000);
  });
  client.on("advertise", (channels) => {
    for (const ch of channels) {
      topics.set(ch.id, ch.topic);
      subscribed.set(client.subscribe(ch.id), ch.id);
    }
  });
  client.on("message", ({ subscriptionId, data }) => {
    const now = Date.now();
    firstMs ??= now;
    lastMs = now;
    const topic = topics.get(subscribed.get(subscriptionId)) ?? "?";
    const c = (counts[topic] ??= [0, 0]);
    c[0] += 1;
    c[1] += data.byteLength;
    if (topic === "/stats") {
      try {
        const t = JSON.parse(decoder.decode(data)).t_s;
        if (typeof t === "number") {
          simT[0] ??= t;
          simT[1] = t;
        }
      } catch {}
    }
  });
}

let done = false;
function finish() {
  if (done) return;
  done = true;
  const wall = firstMs === null ? 0 : (lastMs - firstMs) / 1000;
  process.stdout.write(
    JSON.stringify({ url, seconds, wall_s: wall, sim_t: simT, topics: counts }) + "\n",
  );
  process.exit(0);
}

connect(0);
