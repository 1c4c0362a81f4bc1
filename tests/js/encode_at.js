// Prints the AT datagrams node-ar-drone's UdpControl sends for a fixed
// list of commands (its socket replaced by one that records), as JSON
// strings in send order.
'use strict';
const path = require('path');
const UdpControl = require(path.join(process.env.QUADAPT_AR_DRONE, 'lib/control/UdpControl'));

const sent = [];
const socket = { send: (buf) => sent.push(buf.toString('latin1')), close: () => {} };
const c = new UdpControl({ socket: socket, ip: '127.0.0.1', port: 5556 });
// One datagram per flush; blocking commands (config) go alone.
const steps = [
  () => c.ctrl(5, 0),
  () => c.ref({}),
  () => c.ref({ fly: true }),
  () => c.ref({ emergency: true }),
  () => c.pcmd({}),
  () => c.pcmd({ front: 0.5 }),
  () => c.pcmd({ back: 0.8, right: 0.25 }),
  () => c.pcmd({ front: 0.5, left: 0.25, up: 0.75, clockwise: 0.1 }),
  () => c.pcmd({ down: 0.3, counterClockwise: 1 }),
  () => c.ftrim(),
  () => { c.ref({ fly: true }); c.pcmd({ front: 0.2 }); },
];
for (const s of steps) { s(); c.flush(); }
c.config('general:navdata_demo', 'TRUE');
c.flush();
process.stdout.write(JSON.stringify(sent));
process.exit(0);
