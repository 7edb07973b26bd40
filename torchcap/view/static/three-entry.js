// The parts of three.js the viewer uses, bundled as one global THREE (see BUILD.md).
export {
  AmbientLight, BoxGeometry, BufferAttribute, BufferGeometry, Color, DirectionalLight, DoubleSide, Group,
  InstancedMesh, LineBasicMaterial, LineSegments, Matrix4, Mesh, MeshLambertMaterial, PerspectiveCamera,
  Scene, Sprite, SpriteMaterial, CanvasTexture, Vector3, WebGLRenderer, GridHelper,
} from 'three';
export { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
