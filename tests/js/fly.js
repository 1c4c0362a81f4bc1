// Flies the emulated drone with node-ar-drone's own client: take off,
// forward at 0.3 for 2 s, stop, land. Ports from argv: AT, navdata.
// stdout: one JSON object with the events seen and the navdata extremes.
'use strict';
const path = require('path');
const arDrone = require(process.env.QUADAPT_AR_DRONE);

const ip = '127.0.0.1';
const atPort = parseInt(process.argv[2], 10);
const navPort = parseInt(process.argv[3], 10);
const client = arDrone.createClient({
  ip: ip,
  udpControl: new arDrone.UdpControl({ ip: ip, port: atPort }),
  udpNavdataStream: new arDrone.UdpNavdataStream({ ip: ip, port: navPort }),
});

const report = { events: [], maxVx: -Infinity, minTheta: Infinity, hoverAltitude: null, navdata: 0, finalState: null };
for (const e of ['takeoff', 'hovering', 'flying', 'landing', 'landed']) {
  client.on(e, () => report.events.push(e));
}
client.on('navdata', (n) => {
  report.navdata += 1;
  if (n.demo) {
    report.maxVx = Math.max(report.maxVx, n.demo.xVelocity);
    report.minTheta = Math.min(report.minTheta, n.demo.frontBackDegrees);
    report.finalState = n.demo.controlState;
  }
});

const fail = setTimeout(() => {
  report.error = 'timed out';
  done();
}, 40000);

function done() {
  clearTimeout(fail);
  process.stdout.write(JSON.stringify(report));
  process.exit(0);
}

client.takeoff(() => {
  report.hoverAltitude = client._lastAltitude;
  client.front(0.3);
  setTimeout(() => {
    client.stop();
    setTimeout(() => {
      client.land(() => setTimeout(done, 300));
    }, 1000);
  }, 2000);
});
