// The Khronos glTF validator on one .glb/.gltf: prints its report (JSON) on stdout.
const fs = require("fs");
const validator = require("gltf-validator");

const file = process.argv[2];
validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {uri: file, maxIssues: 100})
    .then((report) => console.log(JSON.stringify(report)))
    .catch((error) => { console.error(`${file}: ${error}`); process.exit(1); });
