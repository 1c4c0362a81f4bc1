// Decodes navdata datagrams with node-ar-drone's own parseNavdata.
// stdin: JSON array of hex strings; stdout: JSON array, one entry per
// datagram: {"ok": {...}} with the fields quadapt compares, or {"error": msg}.
'use strict';
const path = require('path');
const parseNavdata = require(path.join(process.env.QUADAPT_AR_DRONE, 'lib/navdata/parseNavdata'));

let input = '';
process.stdin.on('data', (d) => { input += d; });
process.stdin.on('end', () => {
  const out = JSON.parse(input).map((hex) => {
    try {
      const n = parseNavdata(Buffer.from(hex, 'hex'));
      const r = {
        header: n.header,
        sequenceNumber: n.sequenceNumber,
        visionFlag: n.visionFlag,
        droneState: n.droneState,
        options: Object.keys(n).filter((k) => !['header', 'droneState', 'sequenceNumber', 'visionFlag'].includes(k)),
      };
      if (n.demo) {
        const d = n.demo;
        r.demo = {
          controlState: d.controlState,
          flyState: d.flyState,
          batteryPercentage: d.batteryPercentage,
          frontBackDegrees: d.frontBackDegrees,
          leftRightDegrees: d.leftRightDegrees,
          clockwiseDegrees: d.clockwiseDegrees,
          altitude: d.altitude,
          xVelocity: d.xVelocity,
          yVelocity: d.yVelocity,
          zVelocity: d.zVelocity,
          frameIndex: d.frameIndex,
        };
      }
      if (n.time !== undefined) r.time = n.time;
      if (n.eulerAngles !== undefined) r.eulerAngles = n.eulerAngles;
      return { ok: r };
    } catch (e) {
      return { error: e.message };
    }
  });
  process.stdout.write(JSON.stringify(out));
});
